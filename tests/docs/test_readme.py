"""The README's commands run as written, in order, in a fresh folder (the four-rooms ones; the
car-on-the-hill runs and `reproduce` take minutes and are run by hand)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"
SLOW = ("car-on-hill", "reproduce", "taxi", "mountain-car")  # the examples: test_gym_example.py


def readme_commands() -> list[str]:
    """Every `ocrirl` command of the README's bash blocks, continuation lines joined, comments
    dropped; the set-up lines give their `ocrirl` part."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S):
        text = re.sub(r"\\\n\s*", " ", block)
        for line in text.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if "&& ocrirl" in line:
                line = line.split("&&", 1)[1].strip()
            if line.startswith("ocrirl") and not any(word in line for word in SLOW):
                commands.append(line)
    return commands


def test_the_readme_four_rooms_commands_run_in_order(tmp_path):
    commands = readme_commands()
    assert len(commands) >= 12 and commands[0].startswith("ocrirl run four-rooms")
    for command in commands:
        result = subprocess.run(
            ["bash", "-o", "pipefail", "-c", command], cwd=tmp_path, capture_output=True, text=True
        )
        assert result.returncode == 0, (command, result.stderr[-2000:])
    for name in ("four-rooms/eval.png", "eval.png", "reward.png", "cmp.png", "piped.h5", "transfer.h5"):
        assert (tmp_path / name).exists(), name
