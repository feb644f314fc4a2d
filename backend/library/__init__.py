"""The demonstration library (Stage I of the paper): episodes → LeRobot v3 files → segmentation → micro-demos →
LanceDB table."""
