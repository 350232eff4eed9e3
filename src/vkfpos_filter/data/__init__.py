"""What the filter reads and writes: predictions, trajectories, estimates, and their files.

- :mod:`.predictions`: the predictions file (``Predictions``, ``load_predictions``, ``save_predictions``);
- :mod:`.trajectory`: ``Trajectory``, the poses and covariances of one method over one sequence;
- :mod:`.trajectory_io`: TUM, KITTI and EuRoC files, and associating them by time;
- :mod:`.estimate`: ``Estimate``, one frame's pose and covariance, as the ``Localizer`` returns it;
- :mod:`.motion_prior`: a hand-held camera's speed, and the bound on what a motion may imply;
- :mod:`.pose_bag`: trajectories out as a ROS 1 bag of PoseWithCovarianceStamped (the ``[ros]`` extra).

May import: :mod:`vkfpos_filter.lie` and the root's helpers.
"""
