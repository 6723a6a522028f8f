# True body shape of the rendered person (not a metaball model).
# segment_lengths_m: rest-pose distances between the keypoints of
# bodyfit_ros.keypoints.SEGMENTS; all but spine are rigid over the sequence.
segment_lengths_m:
  spine: 0.560089
  neck_head: 0.145745
  l_upper_arm: 0.2975
  l_forearm: 0.25375
  r_upper_arm: 0.2975
  r_forearm: 0.25375
  l_thigh: 0.4305
  l_shin: 0.4305
  r_thigh: 0.4305
  r_shin: 0.4305
  shoulder_width: 0.35
  hip_width: 0.175
body:
  height_m: 1.75
  spine_ratio: 0.32
  neck_head_ratio: 0.083
  upper_arm_ratio: 0.17
  forearm_ratio: 0.145
  thigh_ratio: 0.246
  shin_ratio: 0.246
  shoulder_width_ratio: 0.2
  hip_width_ratio: 0.1
  ankle_height_ratio: 0.04
  torso_width_scale: 1.0
  limb_width_scale: 1.0
