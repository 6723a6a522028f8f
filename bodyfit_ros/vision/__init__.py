"""Vision core of bodyfit_ros (numpy/OpenCV only, no ROS).

- :mod:`~bodyfit_ros.vision.calibration` — ``CameraCalibration``, the CameraInfo record;
- :mod:`~bodyfit_ros.vision.camera` — ``CameraModel`` (rectification maps cached, projection,
  rays), ``StereoCameraModel`` (baseline, depth ⇄ disparity, points); the frame conventions
  (raw, rectified, and the stereo frame = the LEFT rectified optical frame, which is the
  frame of ``points2``) are in its docstring;
- :mod:`~bodyfit_ros.vision.stereo` — ``StereoConfig`` (stereo_image_proc's parameters),
  ``StereoProcessor`` (rectify, SGBM/BM, disparity in pixels, points, colours),
  ``valid_window``, ``bad_pixel_rate``;
- :mod:`~bodyfit_ros.vision.silhouette` — ``ColorBackground`` (learned or given),
  ``median_background``, ``DisparityForeground``, ``clean_mask``, ``outline_pixels``,
  ``outline_rays`` (rays in the stereo frame), ``iou``;
- :mod:`~bodyfit_ros.vision.disparity_silhouette` — ``DisparitySilhouette``, strategy (b):
  depth mask (floor pixels by height) whose outline the empty scene's appearance locates;
- :mod:`~bodyfit_ros.vision.scenes` — small ray-cast scenes with exact truth for tests.
"""
