"""The docs site's tutorials run as written: each page's ``python`` blocks and ``bash`` commands, in
order, in a fresh folder holding the tutorials' ``corridor.py``; a block after ``<!-- file: NAME -->``
is written to ``NAME`` instead, and ``text`` blocks are shown, not run. The README's Python runs too."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((REPO / "docs" / "tutorials").glob("*.md"))
README = REPO / "README.md"
PAGES = [*TUTORIALS, README]  # the README's Python runs too; its commands train for minutes
BLOCK = re.compile(r"(?:<!-- file: (?P<file>\S+) -->\n)?```(?P<lang>\w+)\n(?P<code>.*?)```", re.S)
SNIPPET = re.compile(r'^--8<-- "(?P<path>[^"]+)"$', re.M)


def blocks(page: Path) -> list[tuple[str, str, str | None]]:
    """``(language, code, file)`` of each fenced block of ``page``, its snippets filled in."""
    found = []
    for match in BLOCK.finditer(page.read_text()):
        code = SNIPPET.sub(lambda m: (REPO / m["path"]).read_text(), match["code"])
        found.append((match["lang"], code, match["file"]))
    return found


def test_every_tutorial_has_code_that_runs():
    assert len(TUTORIALS) == 6
    for page in TUTORIALS:
        assert any(lang in ("python", "bash") and file is None for lang, _, file in blocks(page)), page.name


@pytest.mark.parametrize("page", PAGES, ids=[page.stem for page in PAGES])
def test_a_tutorial_runs_as_written(page, tmp_path):
    (tmp_path / "corridor.py").write_text((REPO / "examples" / "corridor.py").read_text())
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "OMP_NUM_THREADS": "1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    for lang, code, file in blocks(page):
        if file is not None:
            (tmp_path / file).write_text(code)
            continue
        if lang == "python":
            command = [sys.executable, "-c", code]
        elif lang == "bash" and page != README:
            command = ["bash", "-euo", "pipefail", "-c", code]
        else:
            continue
        done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{page.name}:\n{code}\n{done.stderr[-3000:]}"
