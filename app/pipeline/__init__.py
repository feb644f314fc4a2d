"""``icivla pipeline run``: data → library → retriever → policy → evaluation table in one resumable command.

    doc = run_pipeline(PipelineConfig.named("smoke"), data_dir="data")     # → results/pipeline_smoke.json

Modules: ``config`` (PipelineConfig, its presets and the stages' fingerprints), ``state`` (the state file),
``stages`` (each stage, composed from the existing commands), ``runner`` (skip / continue / refuse, the results),
``errors``.
"""

from app.pipeline.config import STAGES, PipelineConfig
from app.pipeline.errors import ConfigChangedError, PipelineError, StageFailedError
from app.pipeline.runner import run_pipeline, summary_table
from app.pipeline.state import PipelineState

__all__ = ["ConfigChangedError", "PipelineConfig", "PipelineError", "PipelineState", "STAGES", "StageFailedError",
           "run_pipeline", "summary_table"]
