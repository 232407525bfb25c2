"""Helpers the tests share, imported as `tests.support.<module>` (fixtures stay in each folder's conftest.py):
the service's tiny dataset, settings and app client (service.py), the app served over HTTP (live.py), the web
tests' seeded world (web_scene.py), small RGB-D sequences for the dataset readers (rgbd.py), the evaluation
tests' room and camera loop (room.py), the synthetic generator's test settings and geometry (synthetic.py), and
the Dockerfile read as instructions (dockerfile.py)."""
