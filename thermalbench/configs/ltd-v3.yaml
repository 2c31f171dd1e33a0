# Frozen benchmark config of the thermal SLAM benchmark, version 3. Never edit a released config:
# add ltd-v4 instead. Every result records this name and the metric code version.
# ltd-v3 (2026-12-22) has the numbers of ltd-v2 (so the same submission scores the same) and adds the
# evaluation server's policy, the `server` section: a trajectory or depth upload covers at least 90 % of
# a sequence's frames (no score of a few poses exists, so no score locates their ground truth), and each
# archive entry may be at most what its kind needs for the served sequences, checked before unpacking.
name: ltd-v3
description: >-
  ltd-v2's metrics and the evaluation server's policy. Monocular thermal SLAM: trajectories aligned
  with Sim(3) (Umeyama with scale) over all paired frames; depth with per-image median scaling, 1e-3..80 m, no crop; loop detections true within
  10 m and 150 frames, keyframes every 15 frames, same direction within 45 deg, events merged across 2
  keyframes, detection suspended 150 frames after a loop.
trajectory:
  align: sim3
  max_time_diff_ns: 10000000
  rpe_delta: 1
  rpe_distances_m: [10, 50, 100]
  kitti_lengths_m: [100, 200, 300, 400, 500, 600, 700, 800]
  kitti_step: 10
depth:
  min_depth_m: 0.001
  max_depth_m: 80.0
  scaling: median
  range_bins_m: [[0, 20], [20, 40], [40, 80]]
loops:
  name: loops-v1
  keyframe_every: 15
  radius_m: 10.0
  min_separation_frames: 150
  heading_tol_deg: 45.0
  event_gap_keyframes: 2
  event_window_frames: 15
  suspension_frames: 150
submission:
  stamp_tolerance_ns: 1000000
  max_files: 200000
  max_total_bytes: 20000000000
  max_compression_ratio: 200
  max_quaternion_norm_error: 0.001
  max_depth_m: 1000.0
server:
  min_coverage: 0.9
  max_compression_ratio: 100
  max_meta_bytes: 1000000
  max_pose_line_bytes: 256
  max_loop_bytes_per_frame: 4096
  max_depth_overhead_bytes: 65536
