"""`jaxrod grow`: the Chapter 3 morphogenesis command line."""

import json

import numpy as np
import pytest

from jaxrod.internal import main


def test_grow_json_and_figures(tmp_path, capsys):
    argv = ["grow", "--t", "0.4", "--saves", "3", "--intervals", "8", "--json",
            "--out", str(tmp_path)]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("t", "depth", "peak", "width", "aspect", "n3_bar", "sigma_bar", "length"):
        assert len(report[key]) == 3, key
    assert report["successful"] and not report["stopped_before_contact"]
    np.testing.assert_allclose(report["t"], [0.01, 0.205, 0.4])
    np.testing.assert_allclose(report["length"], 1.0 + np.asarray(report["t"]), rtol=1e-6)
    depth = np.asarray(report["depth"])
    assert np.all(np.diff(depth) > 0) and depth[-1] > 0.1  # invaginates downwards, deepens
    assert max(report["peak"]) < 1e-6
    np.testing.assert_allclose(report["aspect"], np.asarray(report["width"]) / depth)
    assert len(report["shapes"]) == 3 and len(report["shapes"][0]["x"]) == 101
    for name in ("shapes.png", "shapes.gif", "measures.png", "grow.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "grow.json").read_text())["depth"] == report["depth"]


@pytest.mark.parametrize("argv", [["--beta", "2"], ["--sigma-w", "0"], ["--rho", "-1"],
                                  ["--t", "0"], ["--intervals", "2"]])
def test_grow_bad_arguments(argv, capsys):
    with pytest.raises(SystemExit) as err:
        main(["grow", *argv])
    assert err.value.code == 2
    assert "must be" in capsys.readouterr().err
