"""Pydantic request/response models of the API, one module per resource (``health``, ``library``, ``recordings``,
``teleop``) and the one ``SubtaskSpan`` they share (``span``)."""
