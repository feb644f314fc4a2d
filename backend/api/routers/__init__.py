"""One router per resource: ``health``, ``tasks``, ``library``, ``recordings``, ``teleop``; each module's
``create_router(...)`` builds an ``APIRouter`` over the objects it serves."""
