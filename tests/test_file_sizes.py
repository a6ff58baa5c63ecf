"""No module of the package over 500 lines (issue 14: small files a reader can hold in mind)."""

from pathlib import Path

LIMIT = 500


def test_no_package_file_is_over_500_lines():
    root = Path(__file__).resolve().parents[1] / "psairl_jax"
    sizes = {str(p.relative_to(root)): len(p.read_text(encoding="utf-8").splitlines()) for p in root.rglob("*.py")}
    assert len(sizes) > 20  # the package was found
    assert {p: n for p, n in sizes.items() if n > LIMIT} == {}
