"""The numbers of README.md, the model cards, docs/results/*.md, docs/performance.md and docs/guide.md
that come from a data file are rendered from it by the scripts/render_*.py: a committed page that no
longer matches a fresh render of the committed files fails here, naming the file and the block that
differ, so nothing is retyped by hand and nothing goes stale."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RENDERERS = sorted(p.name for p in (ROOT / "scripts").glob("render_*.py") if p.name != "render_common.py")


def test_every_renderer_is_checked():
    assert {"render_table1.py", "render_table1_paper.py", "render_table2.py", "render_grasp6d_card.py",
            "render_performance.py", "render_prose.py", "render_card.py"} <= set(RENDERERS)


@pytest.mark.parametrize("script", RENDERERS)
def test_the_committed_pages_match_their_data(script):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--check"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, (f"scripts/{script} --check: a committed page disagrees with the data it is rendered "
                                 f"from (run scripts/{script} and commit the pages):\n{out.stderr}{out.stdout}")


def test_the_pages_stay_short():
    assert len((ROOT / "README.md").read_text().splitlines()) < 200
    assert len((ROOT / "acevis" / "core" / "model" / "CARD.md").read_text().splitlines()) <= 150


def load(script: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(script, ROOT / "scripts" / f"{script}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_stale_page_is_named_with_its_block(tmp_path, monkeypatch, capsys):
    mod = load("render_prose")
    for name in ("README", "GUIDE"):
        fake = tmp_path / getattr(mod, name).name
        fake.write_text(getattr(mod, name).read_text())
        monkeypatch.setattr(mod, name, fake)
    monkeypatch.setattr(sys, "argv", ["render_prose.py", "--check"])
    assert mod.main() == 0
    mod.GUIDE.write_text(mod.GUIDE.read_text().replace("5,371 -> 10,732", "5,371 -> 10,733", 1))
    capsys.readouterr()
    assert mod.main() == 1
    err = capsys.readouterr().err
    assert f"{mod.GUIDE}: block bench-areas; line " in err and "10,733" in err and str(mod.README) not in err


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


def test_a_changed_table1_number_is_caught(tmp_path, monkeypatch, capsys):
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
    mod.CARD.write_text(mod.CARD.read_text().replace("**ace-nbv 90.2 %", "**ace-nbv 91.2 %", 1))
    assert mod.main() == 1
    mod.CARD.write_text(mod.CARD.read_text().replace("**ace-nbv 91.2 %", "**ace-nbv 90.2 %", 1)
                        .replace("2,325 samples", "2,326 samples", 1))  # the held-out rows, from the ledger
    capsys.readouterr()
    assert mod.main() == 1
    assert f"{mod.CARD}: block table1-eval" in capsys.readouterr().err




def test_the_card_tables_come_from_the_weights_and_the_versions_ledger(tmp_path, monkeypatch, capsys):
    mod = load("render_card")
    card, versions = tmp_path / "CARD.md", tmp_path / "versions.csv"
    card.write_text(mod.CARD.read_text())
    ledger = mod.VERSIONS.read_text()
    versions.write_text(ledger)
    monkeypatch.setattr(mod, "CARD", card)
    monkeypatch.setattr(mod, "VERSIONS", versions)
    monkeypatch.setattr(sys, "argv", ["render_card.py", "--check"])
    assert mod.main() == 0
    sha = mod.file_sha256(mod.WEIGHTS / "ace_nbv.pt")
    assert f"`{sha}`" in card.read_text()  # the shipped file's own hash, not a typed one
    card.write_text(card.read_text().replace(sha, sha[::-1], 1))
    capsys.readouterr()
    assert mod.main() == 1 and f"{card}: block card-details" in capsys.readouterr().err
    rows = mod.versions()
    shipped = mod.shipped_row(rows, sha)
    versions.write_text(ledger.replace(f"{sha},", f"{sha}x,", 1))
    with pytest.raises(SystemExit, match="0 rows of .*versions.csv have the shipped"):
        mod.main()
    lines = ledger.splitlines()
    wrong = [ln.replace(f",{shipped['table1_ace_nbv']},", ",0.5,") if ln.startswith(sha) else ln for ln in lines]
    versions.write_text("\n".join(wrong) + "\n")
    with pytest.raises(SystemExit, match="table1_ace_nbv 0.5 is not its data's"):
        mod.main()
