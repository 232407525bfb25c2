"""The method / protocol split of config keys, and the protocol changes of a config against a track."""

import pytest

from engine.config import config_schema, load_config
from engine.errors import ConfigError
from engine.protocol import key_roles, protocol_changes


def test_roles_are_declared_on_the_models_and_inherited():
    roles = key_roles(load_config("paper"))
    assert roles["field.type"] == roles["field.lr.grid"] == roles["renderer.type"] == roles["seed"] == "method"
    assert roles["max_frames"] == roles["tracking.iters"] == roles["loss.fs"] == roles["truncation_m"] == "protocol"
    assert roles["mapping.every"] == roles["sampling.surface_samples"] == roles["poses.source"] == "protocol"
    assert roles["device"] == roles["threads"] == "environment"
    # the schema shows the role of every top-level key (nerfslam schema)
    implicit = config_schema()["$defs"]["ImplicitExperiment"]["properties"]
    assert {k: v["x-role"] for k, v in implicit.items()} == {
        k: "method"
        if k in ("field", "renderer", "seed")
        else "environment"
        if k in ("device", "threads")
        else "protocol"
        for k in implicit
    }


def test_method_keys_keep_a_run_official():
    quick = load_config("quick", overrides=["field.type=hash", "renderer.type=sdf_density", "seed=4", "device=cpu"])
    assert protocol_changes(quick, "quick") == []
    # quick's per-type field keys (the MLP's width) are the track's, not a change
    assert protocol_changes(load_config("quick", overrides=["field.type=mlp", "field.width=64"]), "quick") == []
    assert protocol_changes(load_config(None), "paper") == []  # the defaults are the paper preset


def test_protocol_keys_are_listed():
    config = load_config("quick", overrides=["max_frames=12", "tracking.iters=3", "loss.rgb=1", "truncation_m=0.05"])
    assert protocol_changes(config, "quick") == ["loss.rgb", "max_frames", "tracking.iters", "truncation_m"]
    # the quick preset against the paper track: exactly the keys docs/protocol.md lists as quick's differences
    assert protocol_changes(load_config("quick"), "paper") == [
        "heldout_frames",
        "mapping.every",
        "mapping.first_iters",
        "mapping.first_pixels",
        "mapping.iters",
        "mapping.min_current_pixels",
        "mapping.pixels",
        "mesh_voxel_m",
        "sampling.free_samples",
        "sampling.surface_samples",
        "tracking.edge_px",
        "tracking.iters",
    ]


def test_the_explicit_system_maps_with_given_poses_by_definition():
    explicit = load_config("paper", overrides=["field.type=explicit", "poses.source=gt"])
    assert protocol_changes(explicit, "paper") == []
    changed = load_config("paper", overrides=["field.type=explicit", "poses.source=gt", "mapping.iters=2"])
    assert protocol_changes(changed, "paper") == ["mapping.iters"]


def test_unknown_track():
    with pytest.raises(ConfigError, match="unknown track 'fast'; tracks are presets: paper, quick"):
        protocol_changes(load_config("quick"), "fast")
