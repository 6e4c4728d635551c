"""The docs site: its generated reference pages are current, and it builds strictly.

The configuration, MAVLink parameter and command-line pages are written by
tools/gen_docs.py from the code; a change to a config section, a parameter or a
command's options must come with the regenerated page. Where MkDocs is
installed (the ``docs`` extra), ``mkdocs build --strict`` must succeed: no
broken link, no page missing from the navigation.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tools"))

import gen_docs  # noqa: E402


@pytest.mark.parametrize("path", list(gen_docs.PAGES), ids=lambda p: Path(p).name)
def test_the_generated_page_is_what_the_code_gives_now(path):
    page = REPO / path
    assert page.exists(), f"{path} is missing: run `{gen_docs.REGENERATE}` and commit it"
    assert page.read_text(encoding="utf-8") == gen_docs.PAGES[path](), (
        f"{path} is stale (the code it documents changed): run `{gen_docs.REGENERATE}` and commit it")


def test_check_names_a_stale_page_and_exits_1(tmp_path, monkeypatch, capsys):
    for path, produce in gen_docs.PAGES.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(produce(), encoding="utf-8")
    monkeypatch.setattr(gen_docs, "REPO", tmp_path)
    assert gen_docs.main(["--check"]) == 0
    stale = next(iter(gen_docs.PAGES))
    (tmp_path / stale).write_text("an old page\n", encoding="utf-8")
    capsys.readouterr()
    assert gen_docs.main(["--check"]) == 1
    err = capsys.readouterr().err
    assert stale in err and gen_docs.REGENERATE in err
    assert all(path not in err for path in gen_docs.PAGES if path != stale)


def test_the_command_line_says_what_it_does():
    out = subprocess.run([sys.executable, str(REPO / "tools" / "gen_docs.py"), "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--check" in out.stdout


def test_the_site_builds_strictly(tmp_path):
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not installed (the docs extra: pip install -e '.[docs]'); "
                    "the site's strict build is not checked")
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
