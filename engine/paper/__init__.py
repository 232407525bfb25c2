"""The paper's own numbers and tables (engine/paper/published.json), for the boards and `nerfslam paper`."""
