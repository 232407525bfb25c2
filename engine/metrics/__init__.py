"""Evaluation against ground truth.

* `trajectory`: trajectory files (TUM, Replica traj.txt), Horn/Umeyama alignment, ATE;
* `reconstruction`: Acc / Comp / Comp% / precision / recall / F-score of a mesh;
* `image`: PSNR and Depth L1 of rendered frames;
* `evaluate`: `evaluate_run`, the one entry point that scores a run on a sequence (uses all of the above).

Nothing is imported here: `engine.results` needs only the trajectory writers, and the mesh metrics
pull in open3d and trimesh, which are slow to import.
"""
