"""The 15 named keypoints and the limb segments between them (DESIGN.md §5, §7).

Keypoints are joint rotation centres, in metres, in the left camera's optical frame. Left
and right are the person's own. This module is pure data shared by the body model, the
synthetic renderer and the evaluator.
"""

KEYPOINT_NAMES: tuple[str, ...] = (
    'pelvis',      # midpoint of the two hip centres
    'neck',        # base of the neck, where it meets the torso
    'head',        # centre of the head
    'l_shoulder', 'l_elbow', 'l_wrist',
    'r_shoulder', 'r_elbow', 'r_wrist',
    'l_hip', 'l_knee', 'l_ankle',
    'r_hip', 'r_knee', 'r_ankle',
)

KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

#: Named segments whose lengths the evaluator compares (limb-length error, DESIGN.md §7).
SEGMENTS: dict[str, tuple[str, str]] = {
    'spine': ('pelvis', 'neck'),
    'neck_head': ('neck', 'head'),
    'l_upper_arm': ('l_shoulder', 'l_elbow'),
    'l_forearm': ('l_elbow', 'l_wrist'),
    'r_upper_arm': ('r_shoulder', 'r_elbow'),
    'r_forearm': ('r_elbow', 'r_wrist'),
    'l_thigh': ('l_hip', 'l_knee'),
    'l_shin': ('l_knee', 'l_ankle'),
    'r_thigh': ('r_hip', 'r_knee'),
    'r_shin': ('r_knee', 'r_ankle'),
    'shoulder_width': ('l_shoulder', 'r_shoulder'),
    'hip_width': ('l_hip', 'r_hip'),
}

#: The keypoints that initial clicks must contain at the least (DESIGN.md §5).
REQUIRED_CLICKS: tuple[str, ...] = ('pelvis', 'neck', 'head', 'l_wrist', 'r_wrist',
                                    'l_ankle', 'r_ankle')
