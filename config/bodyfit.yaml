# Defaults of every bodyfit_ros node, one section per node name; pass with
#   ros2 run bodyfit_ros <node> --ros-args --params-file config/bodyfit.yaml
# Keys are "/**/<node>" so the file applies in any namespace (e.g. __ns:=/stereo).
# Generated from the declared parameters (python -m bodyfit_ros.settings --write FILE);
# the unit tests check that every value equals the declared default.
/**/stereo_node:
  ros__parameters:
    # Subscribe to already rectified left/image_rect and right/image_rect instead of image_raw (no undistortion/rectification here).
    use_rectified_input: false
    # Largest stamp difference of a left/right pair, milliseconds; 0 = exact stamps.
    sync.tolerance_ms: 5.0
    # Images buffered per camera while waiting for a partner.
    sync.queue_size: 8
    # A camera whose images stop this long while the other's keep coming is reported (diagnostics WARN; 0 = never), seconds.
    sync.camera_timeout_s: 2.0
    # An image older than the newest by more than this means time jumped back (a bag looped): the synchronizer restarts (0 = never), seconds.
    sync.time_jump_s: 1.0
    # Matcher: 0 = block matching (BM), 1 = semi-global (SGBM).
    stereo_algorithm: 1
    # BM only: odd pre-filter window side, pixels.
    prefilter_size: 9
    # Clip of the pre-filtered image.
    prefilter_cap: 31
    # Odd matching window side; BM needs 5..255, pixels.
    correlation_window_size: 5
    # Smallest disparity searched, pixels.
    min_disparity: 0
    # Number of disparities searched, a positive multiple of 16, pixels.
    disparity_range: 64
    # BM only: minimum texture in the window.
    texture_threshold: 10
    # Largest connected region treated as speckle noise; 0 disables the filter, pixels.
    speckle_size: 100
    # Largest disparity variation inside one connected region, pixels.
    speckle_range: 4
    # Left-right consistency tolerance; -1 disables the check, pixels.
    disp12_max_diff: 1
    # Margin by which the best cost must beat the second best, percent.
    uniqueness_ratio: 10
    # SGBM smoothness penalty for a disparity change of 1 between neighbours; 0 selects 8 * block_size^2.
    P1: 0
    # SGBM smoothness penalty for a disparity change of more than 1 between neighbours (above the penalty for 1); 0 selects 32 * block_size^2.
    P2: 0
    # SGBM full 8-direction dynamic programming (mode HH).
    full_dp: false
    # SGBM mode: 0 SGBM, 1 HH, 2 SGBM_3WAY (parallel), 3 HH4 (full_dp forces 1).
    sgbm_mode: 2
    # Refine the matcher's disparity to sub-pixel by one local registration step (removes SGBM's pixel locking, ~5 cm of depth at 320x240).
    subpixel.enabled: true
    # Gauss-Newton steps (1 is enough after SGBM; more amplifies noise).
    subpixel.iterations: 1
    # Odd side of the summation window, pixels.
    subpixel.window_px: 9
    # Largest correction per step, pixels.
    subpixel.max_step_px: 0.5
    # Smallest sum of squared gradients in the window for a correction, grey levels squared per pixel squared.
    subpixel.min_texture: 1.0
    # Match only the bounding box (with margin_px) of the body's latest projection into the left camera (tracker_node's left/model_mask; offline the previous fit's); the whole frame while there is none, when it is older than max_age_s, and every full_frame_every pairs.
    region.enabled: false
    # Margin around the projection's bounding box, left rectified pixels at 640 px image width (scaled with the width), pixels.
    region.margin_px: 32
    # Every n-th pair is matched whole even with a model mask (0 = never), pairs.
    region.full_frame_every: 15
    # A model mask older than this (than the images) is not used, seconds.
    region.max_age_s: 0.5
    # Publish points2 organized (height x width, NaN invalid) instead of valid points only (height 1).
    points.organized: false
    # Add the packed rgb field from the rectified left image.
    points.color: true
    # Points nearer than this become invalid, metres.
    points.min_depth_m: 0.0
    # Points farther than this become invalid, metres (0 = no limit).
    points.max_depth_m: 0.0
    # Period of the /diagnostics status, seconds.
    diagnostics.period_s: 1.0
    # Repeated problems are logged once per this period, s.
    log.throttle_s: 5.0
    # Reliability of the subscriptions (sensor data: best_effort).
    qos.subscriber.reliability: 'best_effort'
    # History depth of the subscriptions, messages.
    qos.subscriber.depth: 5
    # Durability of the subscriptions.
    qos.subscriber.durability: 'volatile'
    # Reliability of the publishers (system default: reliable).
    qos.publisher.reliability: 'reliable'
    # History depth of the publishers, messages.
    qos.publisher.depth: 10
    # Durability of the publishers.
    qos.publisher.durability: 'volatile'
    # Frames that may wait for a node's worker: 1 = latest wins (a stale frame is dropped, latency stays bounded); more = a queue (no frame dropped while it is not full; latency grows while the node is slower than its input, e.g. a bag played to the end).
    worker.queue_depth: 1
/**/silhouette_node:
  ros__parameters:
    # How the person is found: auto = background learned from the empty pairs seen before the person (nothing person-sized in front of the scene in their disparity, the clicked pair not among them; at most background.learn_frames), guided when the first pair shows the person; guided = from the disparity at start, then around the fitted model's projection against a background learned outside it (no empty scene needed); background = colour model of an empty scene seen first; median = running temporal median. disparity = in front of the background disparity of an empty scene seen first.
    method: 'auto'
    # guided: the latest model mask is used when it is at most this much older than the images (else the silhouettes come without the model, from the disparity), seconds.
    model_mask_max_age_s: 0.5
    # Percentile of the depths of the off-floor points taken as the far layer (the scene behind the person), percent.
    guided.near.far_percentile: 80.0
    # A point is near when it lies this much in front of the far layer, metres.
    guided.near.depth_margin_m: 0.5
    # Nearest depth accepted, metres.
    guided.near.min_depth_m: 0.3
    # Points this high above the floor plane (found once) are not floor, metres.
    guided.near.floor_min_height_m: 0.05
    # Disparity maps searched for the floor before giving up, frames.
    guided.near.floor_tries: 10
    # Smallest near region kept, fraction of the image (a person at 2.7 m covers about 0.06; blobs of matching noise on an empty scene about 0.003).
    guided.near.min_area_fraction: 0.01
    # Half width of the band around the prior's outline where the outline is searched, at 320 px image width (scales with the width), pixels.
    guided.band_px: 8.0
    # Beyond the band, pixels that differ from the learned background are still the person up to this far from the prior (a limb that moved), at 320 px, pixels.
    guided.reach_px: 64.0
    # Closing radius bridging gaps in what differs from the background before it is followed out to reach_px, at 320 px, pixels.
    guided.reach_close_px: 2.0
    # The background learns only pixels farther than this from the prior, the near region and the mask, at 320 px, pixels.
    guided.learn_margin_px: 6.0
    # Before the first fit (the near region as the prior) the background learns only pixels farther than this from it, at 320 px, pixels.
    guided.near_learn_margin_px: 10.0
    # With the model as the prior, pixels of the near region (in front of the scene in the disparity) dilated by this are not learned either, at 320 px (-1 = the near region does not block learning), pixels.
    guided.near_blocks_learning_px: 1.0
    # A pixel differs from the learned background when the RMS over channels of (I - mean) / spread exceeds this.
    guided.threshold: 2.5
    # Floor of the per-pixel spread of the learned background, intensity units (0-255).
    guided.min_spread: 5.0
    # The background averages over about this many frames per pixel (then adapts, as an exponential average), frames.
    guided.adapt_frames: 30
    # Bits per channel of the colour histograms of person and background.
    guided.histogram_bits: 4
    # Where the background is unknown: the colours' log odds are clipped to this (above prior_log_odds: a clearly person-like or wall-like colour overrules the model prior, where the person moved out of the previous fit's projection).
    guided.colour_log_odds_clip: 3.0
    # Where the background is unknown: the model prior's vote (log odds for the person inside it, against outside) added to the colours' log odds.
    guided.prior_log_odds: 2.5
    # The same for the near region (before a fit: SGBM widens it, the colours must be able to overrule it).
    guided.near_prior_log_odds: 1.0
    # Where the background is unknown: the near region's vote (disparity: in front of the scene or not), log odds; with the colours it can overrule the model prior where the person moved out of the previous fit's projection.
    guided.near_log_odds: 2.0
    # Where the background is unknown: the largest vote of the depth layers (which of the person's and the scene's disparity matches the two images better near the near region, bodyfit_ros.vision.depth_layers), log odds (0 = not used).
    guided.depth_layer_log_odds: 0.0
    # How far from the near region the depth layers are tried, at 320 px, pixels.
    guided.depth_layer_radius_px: 6.0
    # Matching cost difference worth one unit of the depth layers' log odds, intensity units (0-255).
    guided.depth_layer_sigma: 8.0
    # Gaussian smoothing of the log odds, at 320 px (0 = none), pixels.
    guided.smooth_px: 1.0
    # A prior or mask covering more of the image is not believed (nothing is learned from that frame).
    guided.max_person_fraction: 0.6
    # background: frames with nobody in view learned as the background at start-up (a given background image replaces them; guided needs none), frames.
    background.learn_frames: 3
    # Background image file of the left camera (PNG/JPG of the raw image size); empty = learn from the first frames (guided: around the person).
    background.left_image: ''
    # Background image file of the right camera.
    background.right_image: ''
    # Frames in the running median background, frames.
    median.window: 25
    # Add every n-th frame to the median window, frames.
    median.every_n: 5
    # Foreground when the RMS over channels of (I - mean) / spread exceeds this many per-pixel spreads.
    color.threshold: 3.0
    # Floor of the per-pixel spread (sensor noise, and the spread of a single given background image), intensity units (0-255).
    color.min_spread: 4.0
    # Darker pixels with the background chromaticity down to this brightness ratio count as shadow, i.e. background (1 = off).
    color.shadow_min_ratio: 1.0
    # Largest chromaticity difference (of rgb / sum) still counted as a shadow.
    color.shadow_max_chroma: 0.03
    # Foreground when the disparity exceeds the learned background disparity by this, pixels.
    disparity.margin_px: 2.0
    # Nearest foreground depth where no background disparity is known (or everywhere when none was learned), metres.
    disparity.min_depth_m: 0.3
    # Farthest foreground depth, metres (0 = no limit).
    disparity.max_depth_m: 0.0
    # Find the floor in the empty scene; pixels whose background is floor are the person when they stand above it.
    disparity.floor: true
    # h_min: height above the floor from which a point is not floor, metres.
    disparity.floor_min_height_m: 0.03
    # Locate the outline by the appearance change near the disparity mask, against the empty scene (needs the raw images too).
    disparity.refine_edges: true
    # How far outside the disparity mask the outline may move, pixels.
    disparity.search_radius_px: 6
    # Changed regions connected to the search band are followed this far from the disparity mask (thin parts the matcher lost, such as a hand over a poster; <= search_radius_px disables this), pixels.
    disparity.reach_px: 24
    # Largest stamp difference between a disparity and its images, milliseconds; 0 = exact stamps.
    disparity.sync_tolerance_ms: 5.0
    # Images buffered per camera while their disparity is being matched.
    disparity.sync_queue_size: 10
    # An input older than the newest by more than this means time jumped back (a bag looped): synchronizer and backgrounds restart (0 = never), seconds.
    time_jump_s: 1.0
    # Opening radius (speckle removal; 0 = none), pixels.
    cleanup.open_radius_px: 1
    # Closing radius (gap bridging; 0 = none), pixels.
    cleanup.close_radius_px: 0
    # Largest connected components kept (0 = all).
    cleanup.max_components: 1
    # Smallest component kept, fraction of the image.
    cleanup.min_area_fraction: 0.002
    # Fill holes (background regions not connected to the image border) inside the silhouette.
    cleanup.fill_holes: true
    # Largest hole filled, fraction of the image (a real gap, such as between a hand on the hip and the body, stays open; 0 = fill all holes).
    cleanup.max_hole_area_fraction: 0.001
    # Period of the /diagnostics status, seconds.
    diagnostics.period_s: 1.0
    # Repeated problems are logged once per this period, s.
    log.throttle_s: 5.0
    # Reliability of the subscriptions (sensor data: best_effort).
    qos.subscriber.reliability: 'best_effort'
    # History depth of the subscriptions, messages.
    qos.subscriber.depth: 5
    # Durability of the subscriptions.
    qos.subscriber.durability: 'volatile'
    # Reliability of the publishers (system default: reliable).
    qos.publisher.reliability: 'reliable'
    # History depth of the publishers, messages.
    qos.publisher.depth: 10
    # Durability of the publishers.
    qos.publisher.durability: 'volatile'
    # Frames that may wait for a node's worker: 1 = latest wins (a stale frame is dropped, latency stays bounded); more = a queue (no frame dropped while it is not full; latency grows while the node is slower than its input, e.g. a bag played to the end).
    worker.queue_depth: 1
/**/tracker_node:
  ros__parameters:
    # Largest stamp difference between points2 and the silhouettes, milliseconds; 0 = exact stamps.
    sync.tolerance_ms: 5.0
    # Messages buffered per input while waiting for partners (silhouettes wait for the slower stereo cloud: cover its latency at the camera rate).
    sync.queue_size: 15
    # An input older than the newest by more than this means time jumped back (a bag looped): synchronizer and track restart (0 = never), seconds.
    sync.time_jump_s: 1.0
    # Synchronize points2 with left/right silhouettes (false: points only).
    silhouettes.enabled: true
    # A cloud whose silhouettes have not come after this long is tracked with its points only (0 = wait for them forever), seconds.
    silhouettes.timeout_s: 1.0
    # Before the first silhouette arrives, clouds wait this long (from the first cloud) before being tracked with points only, seconds.
    silhouettes.startup_timeout_s: 10.0
    # Publish left/model_mask and right/model_mask (the body's projection at each fit, for silhouette_node's guided method).
    publish.model_masks: true
    # Also publish joint_states/markers for frames whose state is lost.
    publish.lost_frames: true
    # Opacity of the metaball ellipsoids.
    markers.alpha: 0.6
    # Diameter of the keypoint spheres, metres.
    keypoints.diameter_m: 0.05
    # robot_description is republished when a shape coefficient changes by more.
    description.shape_tolerance: 0.002
    # Period of the /diagnostics status, seconds.
    diagnostics.period_s: 1.0
    # Repeated problems are logged once per this period, s.
    log.throttle_s: 5.0
    # Residual of stereo points: metric pseudo-distance (metres) or the paper's algebraic field distance (bodyfit_ros.fit.observations).
    tracker.point_kind: 'metric'
    # A priori standard deviation of a stereo point (eq. 10; field units for algebraic points; point_disparity_sigma_px adds the depth resolution in quadrature), metres.
    tracker.point_sigma_m: 0.03
    # Disparity standard deviation of the stereo points, added to metric points' sigma as their depth error at the median depth (0 = off), pixels.
    tracker.point_disparity_sigma_px: 0.0
    # Robust loss of the stereo points.
    tracker.point_loss: 'cauchy'
    # Scale of the robust loss, standard deviations.
    tracker.point_loss_scale: 2.0
    # Outline rays must graze the skin (paper §2.3).
    tracker.use_silhouettes: true
    # A priori standard deviation of an outline ray, metres.
    tracker.silhouette_sigma_m: 0.015
    # Rays through the inside of the silhouettes must meet the skin.
    tracker.use_coverage: true
    # A priori standard deviation of a coverage ray, metres.
    tracker.coverage_sigma_m: 0.02
    # Coverage rays per camera, picked among the silhouette pixels the model (at the frame's start) does not cover.
    tracker.max_coverage_rays: 200
    # Model points must project inside the silhouettes.
    tracker.use_inside: true
    # A priori standard deviation of the inside term, pixels.
    tracker.inside_sigma_px: 3.0
    # Metaball centres of one part must stay out of other parts (bodyfit_ros.fit.interpenetration).
    tracker.use_interpenetration: true
    # A priori standard deviation of the interpenetration prior, metres.
    tracker.interpenetration_sigma_m: 0.01
    # Temporal smoothness: root translation sigma per frame, around the prediction, metres.
    tracker.motion_sigma_m: 0.05
    # Temporal smoothness: root rotation sigma per frame, radians.
    tracker.motion_sigma_rad: 0.15
    # Temporal smoothness: joint angle sigma per frame, radians.
    tracker.joint_sigma_rad: 0.25
    # Predict each frame with the last frame-to-frame change.
    tracker.constant_velocity: false
    # LM iterations per frame.
    tracker.max_iterations: 10
    # A fit ends when its rounds lower the cost by less than this fraction (stall_rounds).
    tracker.cost_tol: 0.003
    # An elbow or knee that changed by more than this in one frame is re-fitted from its previous value (the lower cost wins), radians.
    tracker.hinge_jump_rad: 0.35
    # Silhouette disagreement (coverage + inside cost) above which each arm is re-started from canonical configurations (the lower cost wins); 0 = never.
    tracker.arm_retry_cost: 40.0
    # LM steps from every start of a re-try (hinges, arms) before the best goes on.
    tracker.retry_probe_iterations: 3
    # LM steps from every start of a re-try before the clearly worse starts are dropped (retry_screen_keep go on to retry_probe_iterations); 0 = no screening (the default: one step kept a worse start on a 640x480 sequence, +1.7 mm).
    tracker.retry_screen_iterations: 0
    # Starts of a re-try (the lowest cost after retry_screen_iterations) that go on probing.
    tracker.retry_screen_keep: 3
    # Arm re-tries stop once the fit explains the silhouettes (their cost at most arm_retry_cost); off = both arms are always re-tried (the default: on cost 4.9 mm on a 320x240 sequence).
    tracker.retry_until_explained: false
    # The first arm is re-tried once more after the second arm's re-try lowered the cost: always, or only while the fit still leaves the silhouettes unexplained (their cost above arm_retry_cost).
    tracker.retry_first_arm_again: 'unexplained'
    # Re-try probes (the lowest first) that go on for the rest of max_iterations.
    tracker.retry_continued: 1
    # Widening of the re-started arm joints' temporal sigma (joint_sigma_rad) while probing.
    tracker.retry_prior_scale: 3.0
    # A re-try's probe whose re-started joints came back within this of the fit's own values (largest difference) found the same minimum and does not go on; 0 = every probe goes on, radians.
    tracker.retry_same_basin_rad: 0.175
    # Re-tries (folded hinges, arms) start, and their probes go on, only while the frame has taken less than this; 0 = no limit (the default: a budget makes the result depend on the machine's speed), seconds.
    tracker.retry_budget_s: 0.0
    # Stereo points (an even subsample, weighted to stand for all) in the probes of the re-tries; the continued fits use all the data.
    tracker.coarse_points: 1000
    # Rays per silhouette term (an even subsample) in the probes of the re-tries.
    tracker.coarse_rays: 300
    # LM steps between re-freezing the metric scales (1 = every step; more is faster and less robust).
    tracker.iterations_per_round: 1
    # Rounds in a row without a lower re-frozen cost that end a fit.
    tracker.stall_rounds: 2
    # Newton steps of the search for each silhouette ray's closest point.
    tracker.ray_refine_steps: 3
    # Frames after (re-)initialisation in which the shape is fitted too (pulled toward the previous shape by shape_sigma).
    tracker.shape_frames: 0
    # Pull toward the previous shape while it is fitted (relative sigma).
    tracker.shape_sigma: 0.05
    # Track lost below this fraction of explained stereo points ...
    tracker.lost_inlier_ratio: 0.3
    # ... and with the model this far outside the silhouettes on average (with no silhouettes, on the inlier ratio alone), pixels.
    tracker.lost_outside_px: 6.0
    # Fewer stereo points than this: no person in the frame.
    tracker.min_points: 150
    # Sigma of a clicked key point in the image, pixels.
    tracker.click_sigma_px: 2.0
    # Sigma of the stereo disparity a click's depth comes from, pixels.
    tracker.click_disparity_sigma_px: 0.25
    # Sigma of how far a clicked joint lies behind the skin, metres.
    tracker.click_anatomy_sigma_m: 0.02
    # Pull of the width coefficients fitted on the clicked frame toward the keypoint fit (relative sigma).
    tracker.init_width_sigma: 0.03
    # Pull of the length coefficients fitted on the clicked frame toward the keypoint fit (relative sigma).
    tracker.init_length_sigma: 0.01
    # Keep the clicked key points as observations in the first fit to the image data (off: they only give the starting pose and shape).
    tracker.keep_clicks: true
    # Stereo points kept per frame (an even subsample; the paper's "about 4000").
    frame.max_points: 4000
    # Outline pixels kept per silhouette (evenly along the contour).
    frame.max_rays_per_camera: 300
    # A silhouette covering more of its image than this is not believed (a mask stream gone all-foreground): the frame is fitted without it, and says so.
    frame.max_silhouette_fraction: 0.6
    # Outline pixels without a depth edge within this radius (the stereo depths around them span less than doubtful_depth_m) are doubtful and left out: the silhouette's edge is not where the person meets what lies behind (0 = every outline pixel used), pixels.
    frame.doubtful_outline_px: 0
    # Depth step that counts as an edge for doubtful_outline_px, metres.
    frame.doubtful_depth_m: 0.3
    # Use the silhouette pixels marked doubtful (mono8 128: the person only because the model's projection at the previous fit says so, the background there unknown) like the others; off = their outline pixels are left out and no coverage ray goes through them (they repeat the previous fit, they do not observe this frame).
    frame.use_doubtful_labels: false
    # Keep only stereo points whose left pixel lies on the (dilated) silhouette.
    frame.mask_points: true
    # Dilation of the silhouette for mask_points, pixels.
    frame.mask_dilation_px: 3
    # Stereo points nearer than this are dropped, metres.
    frame.min_depth_m: 0.3
    # Stereo points farther than this are dropped, metres.
    frame.max_depth_m: 8.0
    # With a known floor plane, points less than this above it are dropped, metres.
    frame.floor_margin_m: 0.04
    # Without a silhouette, stereo points farther than this outside the predicted body's metaballs (or the clicked key points' reach) are dropped, metres.
    frame.body_gate_m: 0.15
    # Find the floor plane (RANSAC, near-horizontal for an upright camera) in the first clouds and drop its points (frame.floor_margin_m); off by default: on the rendered sequences it removed the soles and the track degraded.
    floor.remove: false
    # Clouds searched for the floor before giving up, clouds.
    floor.tries: 10
    # clicks.yaml (DESIGN.md §5): start the track at the clicked pair (first frame with stamp >= stamp_ns); empty = /clicked_point or automatic.
    init.clicks_file: ''
    # The clicks file is used on the first frame after its stamp_ns only if that frame is at most this much later (else automatic initialisation; 0 = any delay), seconds.
    init.clicks_max_delay_s: 0.5
    # Keypoints to click with RViz Publish Point (/clicked_point), in this order.
    init.click_order: ['pelvis', 'neck', 'head', 'l_wrist', 'r_wrist', 'l_ankle', 'r_ankle']
    # Frames in a row with too few person points (the person left the view) after which the track is forgotten: the next ones are no_person, and the person's return starts a new track automatically (0 = coast for ever, lost), frames.
    init.forget_after_frames: 15
    # Reliability of the subscriptions (sensor data: best_effort).
    qos.subscriber.reliability: 'best_effort'
    # History depth of the subscriptions, messages.
    qos.subscriber.depth: 5
    # Durability of the subscriptions.
    qos.subscriber.durability: 'volatile'
    # Reliability of the publishers (system default: reliable).
    qos.publisher.reliability: 'reliable'
    # History depth of the publishers, messages.
    qos.publisher.depth: 10
    # Durability of the publishers.
    qos.publisher.durability: 'volatile'
    # Frames that may wait for a node's worker: 1 = latest wins (a stale frame is dropped, latency stays bounded); more = a queue (no frame dropped while it is not full; latency grows while the node is slower than its input, e.g. a bag played to the end).
    worker.queue_depth: 1
