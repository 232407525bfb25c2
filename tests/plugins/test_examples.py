"""The example plugins of examples/plugins, installed with pip into a fresh venv as an operator installs them:
listed by `nerfslam plugins`, in `nerfslam schema`, and run by `nerfslam run` in the unified loop; a type nothing
registers and a builder that raises are clear errors that write nothing."""

from __future__ import annotations

import json
import os
import math
import subprocess
import sys
from pathlib import Path

import pytest

from engine.data.synthetic.generate import generate_scene
from tests.support.plugins import ROOT, nerfslam


@pytest.fixture(scope="module")
def tiny_lab(tmp_path_factory) -> Path:
    return generate_scene(tmp_path_factory.mktemp("synth"), "lab", 100, 64, 48, seed=0, fmt="replica", progress=False)


# a few frames of the tiny lab loop (tests/test_engine_e2e.py's cut-down protocol, fewer frames and steps)
TINY = [
    "max_frames=10", "mapping.first_iters=60", "mapping.first_pixels=384", "mapping.iters=8", "mapping.pixels=384",
    "sampling.free_samples=16", "sampling.surface_samples=8", "tracking.iters=8", "tracking.pixels=384",
    "tracking.edge_px=4", "tracking.lr_rot=0.003", "tracking.lr_trans=0.003", "heldout_frames=1", "mesh_voxel_m=0.08",
    "mapping.every=5",
]  # fmt: skip


def _sets(items: list[str]) -> list[str]:
    return [arg for item in items for arg in ("--set", item)]


def test_nerfslam_plugins_lists_the_installed_examples_with_their_versions(plugin_python):
    listed = nerfslam(plugin_python, "plugins", "--json")
    assert listed.returncode == 0, listed.stderr
    rows = {(r["kind"], r["type"]): r for r in json.loads(listed.stdout)}
    kplanes, occupancy = rows[("F", "kplanes")], rows[("G", "occupancy")]
    assert (kplanes["package"], kplanes["version"], kplanes["label"]) == ("nerfslam-kplanes", "0.1.0", "K-Planes")
    assert kplanes["parameter_kinds"] == ["plane", "decoder"] and kplanes["sparse_kinds"] == []
    assert "Fridovich-Keil" in kplanes["citation"] and not kplanes["builtin"]
    assert (occupancy["package"], occupancy["version"], occupancy["label"]) == (
        "nerfslam-occupancy",
        "0.1.0",
        "Occupancy",
    )
    assert rows[("F", "dense")]["builtin"] and rows[("F", "dense")]["package"] == "nerfslam-bench"
    assert rows[("F", "hash")]["sparse_kinds"] == ["grid"] and rows[("G", "sdf_surface")]["needs_gradient"]
    table = nerfslam(plugin_python, "plugins").stdout
    assert "kplanes" in table and "nerfslam-occupancy  0.1.0" in table
    # the project's own environment has only the built-ins: the examples are not imported from the tree
    plain = json.loads(nerfslam(sys.executable, "plugins", "--json").stdout)
    assert {r["package"] for r in plain} == {"nerfslam-bench"}


def test_nerfslam_schema_holds_the_plugins_keys(plugin_python):
    schema = json.loads(nerfslam(plugin_python, "schema").stdout)
    defs = schema["$defs"]
    assert defs["KPlanesConfig"]["properties"]["type"]["const"] == "kplanes"
    assert {"init_low", "init_high", "levels", "structure", "lr"} <= set(defs["KPlanesConfig"]["properties"])
    assert defs["OccupancyConfig"]["properties"]["sharpness"]["default"] == 10.0
    plain = json.loads(nerfslam(sys.executable, "schema").stdout)
    assert "KPlanesConfig" not in plain["$defs"] and "DenseField" in plain["$defs"]


def test_a_type_nothing_registers_lists_the_installed_ones_and_writes_nothing(tiny_lab, tmp_path):
    out = tmp_path / "run"
    done = nerfslam(sys.executable, "run", "--set", "field.type=kplanes", "--dataset", str(tiny_lab), "--out", str(out))
    assert done.returncode == 2
    assert "field.type: unknown type 'kplanes'" in done.stderr
    assert "installed: mlp, dense, hash, triplane, factorisation, dense+tri, hash+tri, explicit" in done.stderr
    g = nerfslam(
        sys.executable, "run", "--set", "renderer.type=occupancy", "--dataset", str(tiny_lab), "--out", str(out)
    )
    assert g.returncode == 2 and "installed: sdf_direct, sdf_density, sdf_surface" in g.stderr
    assert not out.exists()


def test_a_builder_that_raises_names_the_plugin_and_writes_nothing(plugin_python, tiny_lab, tmp_path):
    out = tmp_path / "run"
    args = ["run", "--preset", "quick", *_sets(["field.type=raises", "max_frames=2"])]
    done = nerfslam(plugin_python, *args, "--dataset", str(tiny_lab), "--out", str(out))
    assert done.returncode == 2
    assert (
        "field.type 'raises' (nerfslam-raises 0.2.0): its builder raised ValueError: this F refuses every box"
        in done.stderr
    )
    assert not out.exists()


def test_a_plugin_structure_it_does_not_declare_is_refused(plugin_python, tiny_lab, tmp_path):
    # K-Planes declares all three structures; the hybrid built-ins only coupled_base, by the same mechanism
    script = (
        "from engine.config import load_config\n"
        "from engine.errors import ConfigError\n"
        "print(load_config('quick', overrides=['field.type=kplanes', 'field.structure=decoupled']).field.type)\n"
        "try:\n"
        "    load_config('quick', overrides=['field.type=kplanes', 'field.init_low=0.6'])\n"
        "except ConfigError as exc:\n"
        "    print(exc.issues)\n"
    )
    done = subprocess.run([str(plugin_python), "-c", script], capture_output=True, text=True, cwd=ROOT, check=True)
    first, second = done.stdout.splitlines()
    assert first == "kplanes"
    assert "field" in second and "init_low (0.6) must be below init_high (0.5)" in second


def test_the_memory_budget_counts_a_plugin_on_the_meta_device_and_reports_a_raising_builder(plugin_python):
    script = (
        "import torch\n"
        "from engine.budget import estimate, over_budget\n"
        "from engine.config import load_config\n"
        "from engine.fields import build_field\n"
        "box = [[0.0, 2.0], [0.0, 2.0], [0.0, 2.0]]\n"
        "config = load_config('quick', overrides=['field.type=kplanes', 'renderer.type=occupancy'])\n"
        "with torch.device('meta'):\n"
        "    planes = sum(p.numel() for p in build_field(config.field, box).encoding.parameters())\n"
        "print(planes, estimate(config, box).parameters, build_field(config.field, box).num_parameters())\n"
        "print(over_budget(config, box, 1e3)[0][0])\n"
        "print(over_budget(load_config('quick', overrides=['field.type=raises']), box, 1e9))\n"
    )
    done = subprocess.run([str(plugin_python), "-c", script], capture_output=True, text=True, cwd=ROOT, check=True)
    counts, too_big, raising = done.stdout.splitlines()
    planes, estimated, built = map(int, counts.split())
    # 8 features on 3 planes per scale: 10 x 10 vertices at 0.24 m cells over 2 m, 35 x 35 at 0.06 m
    assert planes == 3 * 8 * (10 * 10 + 35 * 35)
    assert estimated == built > planes
    assert too_big == "field.fine_cell_m"
    assert raising.startswith("[('field.type', \"field.type 'raises' (nerfslam-raises 0.2.0): its builder raised")


@pytest.mark.slow
def test_kplanes_and_occupancy_run_the_unified_loop_to_a_finite_ate(plugin_python, tiny_lab, tmp_path):
    """K-Planes as F and occupancy rendering as G together in the unified loop: a finite ATE under the lab
    target (docs/benchmarks.md: ATE < 3 cm), the plugins' versions in the provenance, their labels on a board."""
    out = tmp_path / "run"
    args = ["run", "--preset", "quick", *_sets([*TINY, "field.type=kplanes", "renderer.type=occupancy"])]
    done = nerfslam(plugin_python, *args, "--dataset", str(tiny_lab), "--out", str(out), "--eval-samples", "20000")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "succeeded" and metrics["frames"] == 10
    assert math.isfinite(metrics["ate_cm"]) and metrics["ate_cm"] < 3.0
    assert metrics["provenance"]["plugins"] == {"field:kplanes": "0.1.0", "renderer:occupancy": "0.1.0"}
    config = json.loads((out / "config.json").read_text())
    assert config["field"]["type"] == "kplanes" and config["renderer"]["type"] == "occupancy"
    labels = subprocess.run(
        [str(plugin_python), "-c", f"from engine.labels import describe; print(describe({config!r}))"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    ).stdout
    assert labels.strip() == "Labels(field='K-Planes', renderer='Occupancy', structure='Coupled(base)', dims='8x2')"


@pytest.mark.services
@pytest.mark.slow
def test_the_service_sends_a_plugin_run_only_to_the_worker_that_has_it(plugin_python):
    """tests/plugins/service_scenario.py in the plugins' venv: the service and a worker with the plugins run
    there, a second worker with the project's python has none."""
    env = {**os.environ, "NERFSLAM_TEST_PLAIN_PYTHON": sys.executable}
    done = subprocess.run(
        [str(plugin_python), "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/plugins/service_scenario.py"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout[-4000:] + done.stderr[-2000:]


def test_the_demo_with_plugins_submits_one_run_per_installed_plugin_beside_its_own(plugin_python):
    """`nerfslam demo --plugins`: the demo's own run (Dense x SDF(direct)), then each installed plugin with the
    built-in partner of that run, on the same preset and overrides, so their rows join the demo board."""
    code = (
        "import json; from server.demo import demo_submissions; "
        "print(json.dumps(demo_submissions('demo-lab', ['max_frames=20'], plugins=True)))"
    )
    done = subprocess.run([str(plugin_python), "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    bodies = json.loads(done.stdout)
    assert [(b["method_name"], b["overrides"]) for b in bodies] == [
        ("Dense grid, SDF(direct), quick", ["max_frames=20"]),
        ("K-Planes (nerfslam-kplanes 0.1.0), SDF(direct), quick", ["max_frames=20", "field.type=kplanes"]),
        ("Raises (nerfslam-raises 0.2.0), SDF(direct), quick", ["max_frames=20", "field.type=raises"]),
        ("Occupancy (nerfslam-occupancy 0.1.0), Dense grid, quick", ["max_frames=20", "renderer.type=occupancy"]),
    ]
    assert all(b["scenario"] == "demo-lab" and b["preset"] == "quick" for b in bodies)
    plain = subprocess.run(
        [sys.executable, "-c", code.replace("plugins=True", "plugins=False")], capture_output=True, text=True, cwd=ROOT
    )
    assert [b["method_name"] for b in json.loads(plain.stdout)] == ["Dense grid, SDF(direct), quick"]
