"""The gpdata command line: exit codes, JSON shapes, --help examples."""
import json
import shutil

import pytest
from click.testing import CliRunner
from conftest import SIM_FIXTURES, SPEC_FIXTURES

from gp_data.cli.main import main

PANEL_KEYS = {"name", "side", "n_mesh_vertices", "area_cm2", "uv_fit_residual_cm", "outline_hausdorff_cm",
              "rigid_residual_cm"}


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_every_command_has_help_with_example():
    for name, cmd in main.commands.items():
        r = run(name, "--help")
        assert r.exit_code == 0, name
        assert "Example" in r.output, f"{name} --help has no example"


def test_inspect_json_ok_draped():
    r = run("inspect", SIM_FIXTURES[0], "--json")
    assert r.exit_code == 0
    doc = json.loads(r.output)
    assert set(doc) == {"garment", "status", "draped", "error", "panels"}
    assert doc["status"] == "ok" and doc["draped"] is True and doc["error"] is None
    assert doc["garment"] == SIM_FIXTURES[0].name
    for p in doc["panels"]:
        assert set(p) == PANEL_KEYS
        assert p["rigid_residual_cm"] <= 1e-4 and p["uv_fit_residual_cm"] <= 1e-3
        assert p["outline_hausdorff_cm"] <= 0.1 and p["side"] in ("front", "back")


def test_inspect_rigid_garment_text_and_json():
    r = run("inspect", SPEC_FIXTURES[0], "--json")
    assert r.exit_code == 0
    doc = json.loads(r.output)
    assert doc["draped"] is False and doc["panels"]
    assert run("inspect", SPEC_FIXTURES[0]).exit_code == 0


def test_inspect_broken_garment_exits_1_with_category(tmp_path):
    g = tmp_path / SIM_FIXTURES[0].name
    shutil.copytree(SIM_FIXTURES[0], g)
    spec = g / f"{g.name}_specification.json"
    spec.write_text(spec.read_text()[:300])
    r = run("inspect", g, "--json")
    assert r.exit_code == 1
    doc = json.loads(r.output)
    assert doc["status"] == "error" and doc["error"]["category"] == "bad_json"
    assert spec.name in doc["error"]["message"]


def test_library_error_is_one_line_exit_1(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "something").write_text("x")
    r = CliRunner().invoke(main, ["build", str(SPEC_FIXTURES[0].parent), str(out), "--quiet"])
    assert r.exit_code == 1
    assert r.output.strip().startswith("error:") and len(r.output.strip().splitlines()) == 1


@pytest.mark.parametrize("bad", ["1,2,3", "a,b,c,d"])
def test_filter_rejects_bad_bbox(tmp_path, bad):
    r = CliRunner().invoke(main, ["filter", str(tmp_path), str(tmp_path / "o"), "--bbox", bad])
    assert r.exit_code == 2
