"""The registry of F and G (engine.plugins): the built-ins come through the entry points, a plugin that breaks
the contract is refused with what it breaks, builders that fail are named, and the queues follow the plugins."""

from __future__ import annotations

from typing import Literal

import pytest
import torch

from engine.config import load_config
from engine.fields import build_field
from engine.fields.config import DenseField, FieldConfigBase
from engine.fields.dense import DenseGrid
from engine.fields.factorisation import Factorisation
from engine.fields.hash import HashGrid
from engine.fields.triplane import TriPlane
from engine.plugins import (
    FieldPlugin,
    PluginError,
    _contract_errors,
    installed_fields,
    installed_renderers,
    run_builder,
    used_by,
)
from engine.slam.mapper import Mapper
from engine.slam.scene import SceneModel
from server.queues import plugin_queue, plugin_sets, worker_queues

BOUND = [[-0.4, 0.4], [-0.3, 0.5], [-0.2, 0.3]]


def test_the_built_ins_come_through_the_entry_points_in_table_order():
    fields, renderers = installed_fields(), installed_renderers()
    assert list(fields) == ["mlp", "dense", "hash", "triplane", "factorisation", "dense+tri", "hash+tri"]
    assert list(renderers) == ["sdf_direct", "sdf_density", "sdf_surface"]
    assert {p.distribution for p in [*fields.values(), *renderers.values()]} == {"nerfslam-bench"}
    assert fields["dense+tri"].plugin.structures == ("coupled_base",)
    assert fields["hash"].plugin.sparse_kinds == ("grid",) and fields["triplane"].plugin.sparse_kinds == ()
    assert used_by(load_config("quick").model_dump()) == {}  # the built-ins need no worker of their own


@pytest.mark.parametrize(
    ("type_", "encoding"),
    [("dense", DenseGrid), ("hash", HashGrid), ("triplane", TriPlane), ("factorisation", Factorisation)],
)
def test_each_plain_spatial_f_builds_its_own_encoding(type_, encoding):
    """No fallback: every type's builder makes its own encoding (a new type cannot silently become another)."""
    field = build_field(load_config("quick", overrides=[f"field.type={type_}"]).field, BOUND)
    assert type(field.encoding) is encoding  # type: ignore[attr-defined]


class _Config(FieldConfigBase):
    type: Literal["mine"] = "mine"


def _plugin(**changes) -> FieldPlugin:
    values = {"type": "mine", "label": "Mine", "citation": "someone, somewhere 2025", "config": _Config}
    values.update(changes)
    return FieldPlugin(build=lambda cfg, bound: None, **values)  # type: ignore[arg-type]


def test_a_plugin_that_breaks_the_contract_is_told_what_it_breaks():
    assert _contract_errors("field", _plugin()) == []
    assert _contract_errors("renderer", _plugin()) == ["it names a FieldPlugin, not an engine.plugins.RendererPlugin"]
    (wrong_type,) = _contract_errors("field", _plugin(type="yours"))
    assert wrong_type == "config _Config needs the key `type: Literal['yours']`"
    assert _contract_errors("field", _plugin(config=DenseField, type="dense2")) == [
        "config DenseField needs the key `type: Literal['dense2']`"
    ]
    assert "type 'Mine.v2' must be lower case" in _contract_errors("field", _plugin(type="Mine.v2"))[0]
    assert _contract_errors("field", _plugin(structures=("coupled", "twisted"))) == [
        "structures must be a non-empty subset of coupled_base, coupled, decoupled"
    ]
    assert _contract_errors("field", _plugin(parameter_kinds=("decoder",), sparse_kinds=("grid",))) == [
        "sparse_kinds must be among its parameter_kinds"
    ]
    assert _contract_errors("field", _plugin(citation=" ")) == ["citation must name the paper the plugin implements"]


def test_a_builder_that_raises_is_a_plugin_error_naming_the_key_and_package():
    def build():
        raise RuntimeError("no memory for that")

    with pytest.raises(PluginError, match=r"field.type 'dense' \(nerfslam-bench 0.1.0\): its builder raised") as err:
        run_builder("field", "dense", build)
    assert err.value.group == "field"
    with pytest.raises(PluginError, match="renderer.type 'sdf_direct'") as err:
        run_builder("renderer", "sdf_direct", build)
    assert err.value.group == "renderer"


def test_the_mapper_makes_sparse_only_the_kinds_the_plugin_declares():
    for type_, sparse in (("dense", True), ("hash+tri", True), ("triplane", False)):
        config = load_config("quick", overrides=[f"field.type={type_}", "mapping.optimizer=sparse_adam"])
        scene = SceneModel.build(config, torch.tensor(BOUND, dtype=torch.float64), torch.device("cpu"))
        Mapper(scene, config, torch.Generator().manual_seed(0))
        grids = [m for m in scene.field.modules() if isinstance(m, DenseGrid)]
        planes = [m for m in scene.field.modules() if isinstance(m, TriPlane)]
        assert all(g.sparse_grad for g in grids) and (len(grids) > 0) == sparse
        assert not any(p.sparse_grad for p in planes)


def test_queues_carry_the_plugins_a_run_needs():
    assert plugin_queue("evaluation.cpu.tiny", []) == "evaluation.cpu.tiny"
    assert (
        plugin_queue("evaluation.cpu.tiny", ["renderer:occ", "field:kp"]) == "evaluation.cpu.tiny+field:kp+renderer:occ"
    )
    assert plugin_sets(["field:kp", "field:other", "renderer:occ"]) == [
        (),
        ("renderer:occ",),
        ("field:kp",),
        ("field:kp", "renderer:occ"),
        ("field:other",),
        ("field:other", "renderer:occ"),
    ]
    assert worker_queues("cpu", ["tiny"]) == ["evaluation.cpu", "evaluation.cpu.tiny"]
    assert worker_queues("cpu", ["tiny"], {"field:kp": "0.1.0"}) == [
        "evaluation.cpu",
        "evaluation.cpu.tiny",
        "evaluation.cpu.tiny+field:kp",
    ]
