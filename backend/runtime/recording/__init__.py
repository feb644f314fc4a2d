"""Recording episodes to rerun ``.rrd`` files and replaying them in the bundled rerun web viewer (loopback only): a
runtime-level service the sessions write with, and the API and the UI list and replay from."""

from backend.runtime.recording.replay_viewer import ReplayViewer, ReplayViewerError, viewer_url
from backend.runtime.recording.rrd_reader import (
    RecordingInfo, RecordingSummary, find_recording, list_recordings, read_summary, read_texts, recordings_dir,
)
from backend.runtime.recording.rrd_writer import RunRecorder, recording_name

__all__ = [
    "RecordingInfo", "RecordingSummary", "ReplayViewer", "ReplayViewerError", "RunRecorder", "find_recording",
    "list_recordings", "read_summary", "read_texts", "recording_name", "recordings_dir", "viewer_url",
]
