"""The `jaxrod` command line."""

import json
import os

import pytest

import jaxrod.internal
from jaxrod.internal import default_cache_dir, main


def test_bare_buckle_json(capsys):
    assert main(["buckle", "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(report["gamma_crit"] - 2.2621055478696) < 1e-10
    assert abs(report["gamma_inf"] - 2.1306623862918) < 1e-10


def test_cli_turns_the_compilation_cache_on(monkeypatch, capsys):
    """`jaxrod` turns JAX's persistent compilation cache on in the user cache directory;
    `JAXROD_CACHE_DIR` moves it, `JAXROD_CACHE_DIR=0` (empty, `off`) or `JAXROD_NO_CACHE=1`
    turns it off."""
    calls = []
    monkeypatch.setattr(jaxrod.internal, "enable_compilation_cache",
                        lambda path=None: calls.append(path))
    assert main(["buckle", "--json"]) == 0
    assert calls == [None]  # the default directory, as default_cache_dir() says
    monkeypatch.delenv("JAXROD_CACHE_DIR", raising=False)
    monkeypatch.delenv("JAXROD_NO_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "/xdg")
    assert default_cache_dir() == os.path.join("/xdg", "jaxrod", "jax")
    monkeypatch.setenv("JAXROD_CACHE_DIR", "~/elsewhere")
    assert default_cache_dir() == os.path.expanduser("~/elsewhere")
    for off in ("0", "", "off"):
        monkeypatch.setenv("JAXROD_CACHE_DIR", off)
        assert default_cache_dir() is None
    monkeypatch.setenv("JAXROD_CACHE_DIR", "/somewhere")
    monkeypatch.setenv("JAXROD_NO_CACHE", "1")
    assert default_cache_dir() is None
    monkeypatch.setenv("JAXROD_NO_CACHE", "0")
    assert default_cache_dir() == "/somewhere"


@pytest.mark.parametrize("argv", [["--k", "-1"], ["--L0", "0"], ["--gamma", "nan"],
                                  ["--max-points", "1"]])
def test_bad_arguments_exit_with_message(argv, capsys):
    with pytest.raises(SystemExit) as err:
        main(["buckle", *argv])
    assert err.value.code == 2
    assert "must be" in capsys.readouterr().err


def test_gamma_below_critical_is_refused():
    with pytest.raises(SystemExit, match="not above the critical growth"):
        main(["buckle", "--gamma", "2.0", "--json"])


@pytest.mark.slow
def test_branch_subcritical_fold(tmp_path, capsys):
    assert main(["buckle", "--k", "0.625", "--branch", "--amax", "1.2", "--json",
                 "--out", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["pitchfork"] == "subcritical" and report["gamma2"] < 0
    # AUTO-07p on the thesis's model: first fold at gamma = 4.3133.
    assert abs(report["fold_gamma"] - 4.3133) < 1e-3
    gammas = [p["gamma"] for p in report["branch"]]
    assert min(gammas) >= report["fold_gamma"] - 1e-6
    # Before the fold the branch is unstable, after it stable (thesis section 2.4.1).
    fold = gammas.index(min(gammas))
    assert not report["branch"][max(fold - 1, 1)]["stable"]
    assert report["branch"][-1]["max_abs_y"] > 1.2
    assert (tmp_path / "branch.png").exists() and (tmp_path / "buckle.json").exists()
