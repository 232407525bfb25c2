import json

import pytest

from engine import presets
from engine.config import ConfigError, ImplicitExperiment, config_schema, load_config, preset_config
from engine.grid import leaderboard_grid


def error_of(**kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(**kwargs)
    return str(info.value)


def test_unknown_key_names_the_dotted_path_and_the_valid_keys():
    message = error_of(overrides=["mapping.keyframe_fractoin=0.1"])
    assert "mapping.keyframe_fractoin: unknown key" in message
    assert "keyframe_fraction" in message and "pose_step_every" in message
    # inside a component the keys of the selected type are listed, not the tag pydantic inserts
    message = error_of(overrides=["field.type=hash", "field.log2_tablesize=12"])
    assert "field.log2_tablesize: unknown key" in message and "log2_table_size" in message
    assert "field.hash" not in message


def test_out_of_bounds_and_wrong_type_name_the_key(tmp_path):
    assert "tracking.iters: Input should be greater than or equal to 1" in error_of(overrides=["tracking.iters=0"])
    assert "mapping.keyframe_fraction" in error_of(overrides=["mapping.keyframe_fraction=1.5"])
    assert "loss.tail: Input should be a valid number" in error_of(overrides=["loss.tail=lots"])
    assert "bound: Value error, bound z: min 1.0 must be below max 0.0" in error_of(
        overrides=["bound=[[0,1],[0,1],[1,0]]"]
    )
    bad = tmp_path / "bad.yaml"
    bad.write_text("tracking:\n  pixels: -3\nsampling:\n  jitter: [1]\n")
    message = error_of(file=bad)
    assert "tracking.pixels" in message and "sampling.jitter" in message  # every error, not just the first
    assert "needs path" in error_of(overrides=["poses.source=file"])
    assert "unknown preset 'fast'; choose one of: paper, quick" in error_of(preset="fast")
    assert "key.path=value" in error_of(overrides=["tracking.iters"])


def test_presets_validate_and_paper_is_the_supplementary_protocol():
    paper = preset_config("paper")
    assert paper == ImplicitExperiment()  # the defaults are the paper's protocol
    assert (paper.mapping.first_iters, paper.tracking.iters, paper.tracking.pixels) == (500, 20, 1024)
    assert (paper.mapping.iters, paper.mapping.pixels, paper.mapping.every) == (20, 2048, 5)
    assert paper.mapping.keyframe_fraction == 0.05 and paper.truncation_m == 0.1
    assert (paper.sampling.free_samples, paper.sampling.surface_samples) == (48, 12)
    assert (paper.loss.rgb, paper.loss.depth, paper.loss.fs, paper.loss.center, paper.loss.tail) == (5, 1, 10, 50, 200)
    assert (paper.field.feature_dim, paper.field.levels, paper.field.coarse_cell_m, paper.field.fine_cell_m) == (
        2,
        2,
        0.24,
        0.02,
    )
    assert paper.field.decoder_hidden == 32
    quick = preset_config("quick")
    assert quick.tracking.iters < paper.tracking.iters and quick.field.fine_cell_m > paper.field.fine_cell_m


def test_overrides_apply_in_order_over_preset_and_file(tmp_path):
    file = tmp_path / "c.json"
    file.write_text(json.dumps({"tracking": {"iters": 7, "pixels": 300}, "renderer": {"type": "sdf_density"}}))
    config = load_config(
        preset="quick", file=file, overrides=["tracking.iters=9", "bound=[[0,1],[0,2],[0,3]]", "device=cpu"]
    )
    assert config.tracking.iters == 9 and config.tracking.pixels == 300  # --set beats the file
    assert config.mapping.first_iters == presets.QUICK["mapping"]["first_iters"]  # the preset stays below
    assert config.renderer.type == "sdf_density" and config.bound == [[0, 1], [0, 2], [0, 3]]
    # switching F drops the preset keys the new type does not have (the MLP has no cells)
    mlp = load_config(preset="quick", overrides=["field.type=mlp", "field.structure=coupled"])
    assert mlp.field.type == "mlp" and mlp.field.structure == "coupled"
    assert mlp.field.width == presets.QUICK_FIELD_TYPES["mlp"]["width"] == 128  # quick's keys for that type
    assert mlp.field.fourier_scale == 10.0
    paper_mlp = load_config(preset="paper", overrides=["field.type=mlp"]).field
    assert (paper_mlp.width, paper_mlp.fourier_scale) == (256, 25.0)  # the paper's trunk and bandwidth
    wide = load_config(preset="quick", file=file, overrides=["field.type=mlp", "field.width=200"])
    assert wide.field.width == 200  # an explicit value beats the preset's per-type key


def test_leaderboard_grid_is_15_combinations_in_the_paper_structures():
    grid = leaderboard_grid("quick")
    assert len(grid) == 15 and len({(e.field, e.renderer) for e in grid}) == 15
    structures = {e.field: (e.config.field.type, e.config.field.structure) for e in grid}
    assert structures == {
        "MLP": ("mlp", "coupled"),
        "Dense": ("dense", "coupled_base"),
        "Sparse": ("hash", "decoupled"),
        "Tri.": ("triplane", "decoupled"),
        "Fact.": ("factorisation", "decoupled"),
    }
    assert {e.config.field.width for e in grid if e.field == "MLP"} == {128}  # the board uses quick's MLP
    assert {e.config.field.log2_table_size for e in grid if e.field == "Sparse"} == {14}  # and its hash table
    assert {e.config.renderer.type for e in grid} == {"sdf_direct", "sdf_density", "sdf_surface"}
    assert all(e.config.tracking.iters == presets.QUICK["tracking"]["iters"] for e in grid)


def test_leaderboard_grid_validates_only_the_chosen_labels():
    grid_only = {"field": {"fine_cell_m": 0.04}}  # a key the pure MLP does not have
    with pytest.raises(ConfigError, match="field.fine_cell_m"):
        leaderboard_grid("quick", grid_only)
    chosen = leaderboard_grid("quick", grid_only, fields=["Dense", "Tri."], renderers=["SDF(direct)"])
    assert [(e.field, e.renderer) for e in chosen] == [("Dense", "SDF(direct)"), ("Tri.", "SDF(direct)")]
    assert {e.config.field.fine_cell_m for e in chosen} == {0.04}
    assert leaderboard_grid("quick", fields=[]) == []
    with pytest.raises(ConfigError, match="unknown F label.*Dens;.*Dense"):
        leaderboard_grid("quick", fields=["Dens"])
    with pytest.raises(ConfigError, match="unknown G label.*SDF"):
        leaderboard_grid("quick", renderers=["SDF"])


def test_schema_is_exported_with_descriptions():
    schema = config_schema()
    assert [ref["$ref"] for ref in schema["oneOf"]] == ["#/$defs/ImplicitExperiment", "#/$defs/ExplicitExperiment"]
    implicit, explicit = schema["$defs"]["ImplicitExperiment"], schema["$defs"]["ExplicitExperiment"]
    assert implicit["additionalProperties"] is False and explicit["additionalProperties"] is False
    assert "tracking" in implicit["properties"] and "TrackingConfig" in schema["$defs"]
    assert "tracking" not in explicit["properties"]  # the explicit system does not track


@pytest.mark.parametrize(
    "override, key",
    [
        ("truncation_m=.inf", "truncation_m"),
        ("loss.rgb=.nan", "loss.rgb"),
        ("bound=[[0,.inf],[0,1],[0,1]]", "bound.0.1"),
        ("seed=4294967296", "seed"),
        ("field.lr.grid=-.inf", "field.lr.grid"),
    ],
)
def test_non_finite_numbers_and_seeds_beyond_32_bits_are_config_errors(override, key):
    """A config must stay valid JSON (no NaN / Infinity) and its seed must fit numpy's 32-bit seeding."""
    with pytest.raises(ConfigError) as caught:
        load_config("quick", overrides=[override])
    assert [path for path, _ in caught.value.issues] == [key]
    assert load_config("quick", overrides=["seed=4294967295"]).seed == 2**32 - 1


def test_an_unknown_field_type_lists_every_type_of_both_systems():
    with pytest.raises(ConfigError) as caught:
        load_config(preset="quick", overrides=["field.type=nope"])
    assert caught.value.issues == [
        (
            "field.type",
            "unknown type 'nope': no installed F is called that; installed: mlp, dense, hash, triplane, "
            "factorisation, dense+tri, hash+tri, explicit (`nerfslam plugins` lists them with their packages; "
            "docs/extending.md adds one)",
        )
    ]


def test_a_stored_config_is_rebuilt_as_validated_without_validating_again():
    """trusted_config (the worker's reading of a config the service validated and stored as JSON) gives the same
    model as validating it, for every preset, F and G of both systems; a type this process does not have, or
    another format version, is a ConfigError naming the key."""
    from engine import plugins
    from engine.config import CONFIG_VERSION, trusted_config

    rebuilt = 0
    for preset in presets.names():
        for field_type in [*plugins.installed_fields(), "explicit"]:
            for renderer in plugins.installed_renderers():
                extra = ["poses.source=gt"] if field_type == "explicit" else []
                try:
                    config = load_config(
                        preset, overrides=[f"field.type={field_type}", f"renderer.type={renderer}"] + extra
                    )
                except ConfigError:
                    continue  # e.g. the explicit system with a renderer that needs SDF gradients
                stored = json.loads(json.dumps(config.model_dump(mode="json")))
                trusted = trusted_config(stored, CONFIG_VERSION)
                assert trusted == config and type(trusted.field) is type(config.field)
                assert trusted.model_dump(mode="json") == stored
                rebuilt += 1
    assert rebuilt >= 2 * (len(plugins.installed_fields()) + 1)
    stored = load_config("quick").model_dump(mode="json")
    with pytest.raises(ConfigError, match="field.type: unknown type 'nowhere'"):
        trusted_config({**stored, "field": {**stored["field"], "type": "nowhere"}}, CONFIG_VERSION)
    with pytest.raises(ConfigError, match="format version 7, this engine reads version 1"):
        trusted_config(stored, 7)
