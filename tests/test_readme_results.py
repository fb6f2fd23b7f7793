"""The README's results block and docs/flocking.md's table are generated from the committed
reference outputs (no hand-copied numbers)."""

import shutil
from pathlib import Path

import pytest

from airgnn_mesh.experiments.readme_table import (
    BEGIN,
    END,
    FLOCKING_BEGIN,
    FLOCKING_END,
    flocking_table,
    results_block,
    update_readme,
)

ROOT = Path(__file__).resolve().parents[1]
FIX = "run python -m airgnn_mesh.experiments.readme_table docs/reproduce README.md docs/flocking.md"


def _block(text: str, begin: str, end: str) -> str:
    return begin + text.split(begin, 1)[1].split(end, 1)[0] + end


def test_readme_results_block_equals_the_committed_outputs():
    text = (ROOT / "README.md").read_text()
    want = results_block(ROOT / "docs" / "reproduce", "docs/reproduce/REPORT.md")
    assert _block(text, BEGIN, END) == want, f"README results differ from docs/reproduce: {FIX}"
    assert "± " in want and "claims" in want  # a real table, not an empty block


def test_flocking_doc_table_equals_the_committed_outputs():
    text = (ROOT / "docs" / "flocking.md").read_text()
    want = flocking_table(ROOT / "docs" / "reproduce")
    assert _block(text, FLOCKING_BEGIN, FLOCKING_END) == want, f"docs/flocking.md differs from docs/reproduce: {FIX}"
    assert want.count("\n| beta = ") == 6 and "expert" in want  # six test channels, the expert's row


def test_update_refuses_a_file_without_a_block_and_a_directory_without_flocking(tmp_path):
    plain = tmp_path / "plain.md"
    plain.write_text("no generated block here\n")
    with pytest.raises(ValueError, match="plain.md has no"):
        update_readme(ROOT / "docs" / "reproduce", plain)
    partial = tmp_path / "reproduce"
    partial.mkdir()
    shutil.copy(ROOT / "docs" / "reproduce" / "fig7_flocking_vs_beta.json", partial)
    doc = tmp_path / "flocking.md"
    doc.write_text(f"a\n{FLOCKING_BEGIN}\n{FLOCKING_END}\nb\n")
    with pytest.raises(ValueError, match="has no fig8"):
        update_readme(partial, doc)
    assert update_readme(ROOT / "docs" / "reproduce", doc) is True  # filled in, text around it kept
    text = doc.read_text()
    assert text.startswith("a\n") and text.endswith("\nb\n") and text.count(" ± ") >= 18
    assert update_readme(ROOT / "docs" / "reproduce", doc) is False  # a second run changes nothing
