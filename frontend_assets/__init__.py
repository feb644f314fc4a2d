"""Static files the workbench serves (the landing page and its styles), a data-only package so that they install
with the wheel; ``backend.api.app.assets_dir()`` finds them with ``importlib.resources``."""
