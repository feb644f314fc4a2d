"""The server side, one layer per package: ``library`` (episodes → micro-demos → LanceDB), ``runtime`` (sessions on
the sim, their owner, recording) and ``api`` (FastAPI); ``tests/test_layering.py`` keeps the arrows one way."""
