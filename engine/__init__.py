"""nerfslam-bench engine: the unified neural implicit RGB-D SLAM framework."""
