"""tools/train_gpu.sh: its syntax, its lint, the options it passes, and its refusal without CUDA.

The script itself needs a CUDA GPU and about 10 minutes; these checks need neither.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "train_gpu.sh"


def _commands(text: str) -> list[tuple[str, list[str]]]:
    """``(subcommand, [--options])`` of every ``lightproto SUB ...`` command in a bash script (continuations joined)."""
    joined = re.sub(r"\\\n", " ", text)
    out = []
    for line in joined.splitlines():
        m = re.match(r"\s*(?:[A-Z_]+=\S*\s+)*lightproto\s+([a-z]+)\b(.*)", line)
        if m:
            out.append((m.group(1), re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", m.group(2))))
    return out


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from lightproto.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_script_is_executable_strict_bash_with_valid_syntax():
    text = SCRIPT.read_text()
    assert text.startswith("#!/usr/bin/env bash\n") and "\nset -euo pipefail\n" in text
    assert os.access(SCRIPT, os.X_OK)
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True, capture_output=True)


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck is not installed")
def test_script_passes_shellcheck():
    r = subprocess.run(["shellcheck", str(SCRIPT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout


def test_script_passes_only_options_the_commands_have():
    parsers = _subparsers()
    commands = _commands(SCRIPT.read_text())
    assert {c for c, _ in commands} == {"synth", "train", "evaluate"}
    for sub, options in commands:
        known = {s for a in parsers[sub]._actions for s in a.option_strings}
        assert options and set(options) <= known, (sub, sorted(set(options) - known))
    train_options = {o for c, opts in commands if c == "train" for o in opts}
    assert {"--device", "--amp", "--max-minutes", "--backend", "--targets", "--fg-bce-weight"} <= train_options


def test_the_option_scan_sees_continued_lines_and_skips_other_commands():
    text = ('X=1 lightproto train --data a \\\n    --device cuda\n'
            'echo lightproto --no\n'
            'lightproto synth "$D" --photos "${p[@]}"\n')
    assert _commands(text) == [("train", ["--data", "--device"]), ("synth", ["--photos"])]


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")
def test_script_refuses_to_start_without_cuda(tmp_path):
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    r = subprocess.run(["bash", str(SCRIPT), str(tmp_path / "out")], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode != 0 and "torch.cuda.is_available() is False" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()  # nothing rendered
