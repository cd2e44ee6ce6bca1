"""Build docs/api_example.ipynb from its script twin docs/api_example.py (``# %%`` cells).

    python scripts/make_notebook.py
"""
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]


def cells_of(script: str):
    """(kind, source) of each ``# %%`` cell of a percent-format script."""
    out = []
    for block in script.split("# %%")[1:]:
        head, _, body = block.partition("\n")
        if head.strip() == "[markdown]":
            text = "\n".join(ln[2:] if ln.startswith("# ") else ln.lstrip("#") for ln in body.strip().splitlines())
            out.append(("markdown", text))
        else:
            out.append(("code", body.strip()))
    return out


def build(script=ROOT / "docs" / "api_example.py", notebook=ROOT / "docs" / "api_example.ipynb"):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbformat.v4.new_markdown_cell(s) if k == "markdown" else nbformat.v4.new_code_cell(s)
                for k, s in cells_of(Path(script).read_text())]
    nbformat.write(nb, str(notebook))
    return notebook


if __name__ == "__main__":
    print("->", build())
