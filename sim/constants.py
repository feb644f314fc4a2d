"""Names and layout of the ALOHA 2 robot and of our observation/action keys, spelled once.

Pure Python (no MuJoCo): ``import sim.constants`` loads nothing else, so data-format leaves such as
``models/text_actions.py`` can use the layout.
"""

ARMS = ("left", "right")
ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
# Per arm: 6 joint targets [rad] + gripper opening normalised 0 (closed) .. 1 (open).
ACTION_DIM = 2 * (len(ARM_JOINTS) + 1)
PROPRIO_DIM = ACTION_DIM
# Where each arm's block and gripper sit in the 14-dim action/proprio layout: left 0..6, right 7..13.
ARM_OFFSET = {arm: i * (len(ARM_JOINTS) + 1) for i, arm in enumerate(ARMS)}
GRIPPER_DIM = {arm: ARM_OFFSET[arm] + len(ARM_JOINTS) for arm in ARMS}  # gripper opening 0..1 of each arm
GRIPPER_DIMS = tuple(GRIPPER_DIM.values())  # (6, 13)
JOINT_DIMS = tuple(i for i in range(ACTION_DIM) if i not in GRIPPER_DIMS)  # arm joints [rad]

GRIPPER_CTRL_RANGE = (0.002, 0.037)  # finger slide position [m] of the shipped position servo

# Observation keys.
OBS_IMAGES = "images"
OBS_PROPRIO = "proprio"
OBS_GRIPPER_POS = "gripper_pos"
OBS_OBJECTS = "objects"
ACTION = "action"

# Camera keys → MuJoCo camera names in our scene.
CAMERAS = {
    "overhead": "workspace_cam",
    "wrist_left": "wrist_cam_left",
    "wrist_right": "wrist_cam_right",
}
CAMERA_KEYS = tuple(CAMERAS)  # main (overhead) camera first, then the wrists

CONTROL_HZ = 50
PHYSICS_DT = 0.002
N_SUBSTEPS = round(1.0 / (CONTROL_HZ * PHYSICS_DT))

TABLE_Z = 0.0  # table top height [m] in world (= robot base frame up to the base offset below)
# Both arm bases sit at z=0.02 on the table; gripper positions are reported in this "robot base frame":
# origin midway between the two arm bases, axes of the world.
ROBOT_BASE_ORIGIN = (0.0, -0.019, 0.02)


def gripper_site(arm: str) -> str:
    return f"{arm}/gripper"


def joint_name(arm: str, joint: str) -> str:
    return f"{arm}/{joint}"
