"""The numbers in docs/results/table2.md and the README's Table-2 block are rendered from the data
they come from (scripts/render_table2.py): a committed page that no longer matches a fresh render
of the committed files fails here, so nothing is retyped by hand and nothing goes stale."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_table2_page_and_readme_block_match_their_data():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_table2.py"), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout


def test_a_changed_number_is_caught(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("render_table2", ROOT / "scripts" / "render_table2.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    page, block = mod.render()
    assert block.startswith(mod.START) and block.endswith(mod.END) and "ACE-NBV" in block
    fake = tmp_path / "table2.md"
    fake.write_text(page.replace("Table 2", "Table 3", 1))
    monkeypatch.setattr(mod, "PAGE", fake)
    monkeypatch.setattr(sys, "argv", ["render_table2.py", "--check"])
    assert mod.main() == 1


def test_the_6dof_detector_card_matches_its_checkpoint():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_grasp6d_card.py"), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout
    assert len((ROOT / "acevis" / "core" / "model" / "CARD.md").read_text().splitlines()) <= 150


def test_table1_as_the_paper_ran_it_matches_its_data():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_table1_paper.py"), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout


def test_table1_in_readme_page_and_card_matches_its_data():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_table1.py"), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout
    assert len((ROOT / "README.md").read_text().splitlines()) < 200
    assert len((ROOT / "acevis" / "core" / "model" / "CARD.md").read_text().splitlines()) <= 150


def test_a_changed_table1_number_is_caught(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("render_table1", ROOT / "scripts" / "render_table1.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name in ("README", "PAGE", "CARD"):
        fake = tmp_path / getattr(mod, name).name
        fake.write_text(getattr(mod, name).read_text())
        monkeypatch.setattr(mod, name, fake)
    monkeypatch.setattr(sys, "argv", ["render_table1.py", "--check"])
    assert mod.main() == 0
    mod.CARD.write_text(mod.CARD.read_text().replace("**ace-nbv 90.0 %", "**ace-nbv 91.0 %", 1))
    assert mod.main() == 1


def test_the_performance_page_matches_its_bench_json():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "render_performance.py"), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout
