"""The README's results block is generated from the committed reference outputs (no hand-copied numbers)."""

from pathlib import Path

from airgnn_mesh.experiments.readme_table import BEGIN, END, results_block

ROOT = Path(__file__).resolve().parents[1]


def test_readme_results_block_equals_the_committed_outputs():
    text = (ROOT / "README.md").read_text()
    block = BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END
    want = results_block(ROOT / "docs" / "reproduce", "docs/reproduce/REPORT.md")
    assert block == want, (
        "README results differ from docs/reproduce: run python -m airgnn_mesh.experiments.readme_table "
        "docs/reproduce README.md"
    )
    assert "± " in block and "claims" in block  # a real table, not an empty block
