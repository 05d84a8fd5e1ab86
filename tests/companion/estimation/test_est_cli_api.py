"""The `uwb-eval` command and the public API surface (docstrings, purity of the core)."""

from __future__ import annotations

import ast
import inspect
import json
from pathlib import Path

import pytest

import companion.estimation as est
from companion import eval_cli

ROOT = Path(__file__).resolve().parents[3]


def test_eval_cli_help_lists_the_options(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--mode", "--filter", "--gate-mode", "--plot", "--json", "--t-start", "--yaw-prior-deg"):
        assert opt in out


def test_eval_cli_replays_a_log_and_writes_plot_and_json(synth_hover_path: Path, tmp_path: Path,
                                                         capsys) -> None:
    png, js = tmp_path / "out.png", tmp_path / "out.json"
    rc = eval_cli.main([str(synth_hover_path), "--plot", str(png), "--json", str(js), "--quiet",
                        "--t-end", "15",
                        "--t-start", "8"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "position x" in out and "NEES (9 states)" in out and "chi-square band [2.70, 19.02]" in out
    assert "accepted:" in out and "rejected:" in out
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(js.read_text())
    assert data["n"] == 1401 and max(data["pos"]["std"]) < 0.03
    assert data["nees_band"][1] == pytest.approx(19.02, abs=0.01)


def test_eval_cli_reports_a_bad_file_cleanly(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    assert eval_cli.main([str(bad), "--no-plot"]) == 2
    assert "uwb-eval:" in capsys.readouterr().err


def test_public_core_api_is_documented() -> None:
    missing = []
    for name in est.__all__:
        obj = getattr(est, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            if not (obj.__doc__ and obj.__doc__.strip()):
                missing.append(name)
            if inspect.isfunction(obj):
                params = [p for p in inspect.signature(obj).parameters if p not in ("self",)]
                doc = obj.__doc__ or ""
                if len(params) > 2 and "Parameters" not in doc and not all(p in doc for p in params):
                    missing.append(f"{name}: parameters undocumented")
    assert missing == []


def test_estimation_core_imports_only_numpy_scipy_and_the_standard_library() -> None:
    """... and the project's one rotation module, ``uwbproto.rotation`` (pure: math + numpy)."""
    import sys
    allowed = {"numpy", "scipy", "companion", "uwbproto"} | set(sys.stdlib_module_names)
    bad = []
    for path in sorted((ROOT / "companion" / "estimation").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for n in names:
                top = n.split(".")[0]
                foreign = (n.startswith("companion.") and not n.startswith("companion.estimation")) or (
                    top == "uwbproto" and n not in ("uwbproto", "uwbproto.rotation"))
                compiler = top == "numba" and path.name == "_kernels.py"    # the hot-path kernels' compiler only
                if (top not in allowed and not compiler) or foreign:
                    bad.append(f"{path.name}: {n}")
    assert bad == []
