"""End-to-end CLI: config show, bench sim, render world, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ucmesl_cli.cli.main import main


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_version(capsys):
    code, out, _ = run(["--version"], capsys)
    assert code == 0 and out.startswith("ucmesl ")


def test_help_short_flag(capsys):
    code, out, _ = run(["-h"], capsys)
    assert code == 0 and "bench" in out and "render" in out


def test_config_show_json(capsys):
    code, out, _ = run(["config", "show", "--preset", "smoke", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["preset"] == "smoke" and data["robot"]["v_max"] == 0.5


def test_config_override_file(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text("[episode]\nt_max = 33.0\n")
    code, out, _ = run(["config", "show", "--preset", "smoke", "--config", str(f), "--json"],
                       capsys)
    assert code == 0 and json.loads(out)["episode"]["t_max"] == 33.0


@pytest.mark.parametrize("args, fragment", [
    (["bench", "sim", "--family", "swamp", "--steps", "1"], "unknown family 'swamp'"),
    (["bench", "sim", "--batch", "-4", "--steps", "1"], "--batch must be >= 1"),
    (["bench", "sim", "--degradation", "extreme", "--steps", "1"], "unknown degradation"),
    (["bench", "sim", "--batch", "abc"], "Invalid value"),
    (["config", "show", "--config", "/nonexistent/cfg.toml"], "config file not found"),
    (["config", "show", "--preset", "giant"], "unknown preset"),
    (["render", "world", "--family", "moon"], "unknown family"),
])
def test_bad_input_gives_one_line_error(args, fragment, capsys):
    code, out, err = run(args, capsys)
    assert code != 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and fragment in lines[0]


def test_unreadable_config_file(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_bytes(b"\xff\xfe not toml")
    code, _, err = run(["config", "show", "--config", str(f)], capsys)
    assert code == 1 and err.count("\n") == 1 and err.startswith("error: ")


def test_bench_sim_json(capsys):
    code, out, _ = run(["bench", "sim", "--preset", "smoke", "--family", "flood", "--batch",
                        "2", "--steps", "3", "--repeats", "1", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    for key in ("robot_steps_per_s", "family", "batch", "steps", "workers",
                "breakdown_s_per_step"):
        assert key in data
    assert data["family"] == "flood" and data["batch"] == 2 and data["robot_steps_per_s"] > 0
    assert set(data["breakdown_s_per_step"]) >= {"physics", "lidar", "sensors", "world"}


def test_bench_sim_reference_ratio(capsys):
    code, out, _ = run(["bench", "sim", "--preset", "smoke", "--batch", "2", "--steps", "2",
                        "--repeats", "1", "--reference", "pymunk-rays", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["reference"]["name"] == "pymunk-rays"
    assert data["speedup_vs_reference"] > 0


def test_render_world_refuses_to_overwrite(tmp_path, capsys):
    target = tmp_path / "w.png"
    code, out, _ = run(["render", "world", "--family", "urban", "--seed", "2", "-o",
                        str(target)], capsys)
    assert code == 0 and target.stat().st_size > 10_000
    before = target.read_bytes()
    code, _, err = run(["render", "world", "--family", "urban", "-o", str(target)], capsys)
    assert code == 1 and "exists" in err
    assert target.read_bytes() == before


def test_console_script_exit_code():
    proc = subprocess.run([sys.executable, "-c",
                           "import sys; from ucmesl_cli.cli.main import entry; "
                           "sys.argv=['ucmesl','bench','sim','--family','x']; entry()"],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("error: unknown family")
