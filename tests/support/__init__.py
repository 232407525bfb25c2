"""Helpers the tests share (fixtures stay in each folder's conftest.py): the service's tiny dataset and app
client (service.py), the web tests' seeded world (web_scene.py)."""
