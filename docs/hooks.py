"""MkDocs hook: generate the API reference, the CLI reference, the gallery and the notebook pages.

Nothing here is hand-copied from the code:

- **API reference** (`api/*.md`): every public name re-exported by `jaxrod/__init__.py` and
  `jaxrod/internal.py`, read from those files' `from ... import X as X` statements (so a name
  added there appears here), grouped by the private subpackage it comes from, and rendered by
  mkdocstrings through its *public* path (`::: jaxrod.solve_bvp`), never a private module path.
- **CLI reference** (`cli.md`): the `--help` text of `jaxrod.internal.build_parser()` and of each
  subcommand's parser.
- **Gallery** (`gallery/*`): the page and figures written by `docs/gallery/make_gallery.py` into
  `$JAXROD_GALLERY_DIR` (default `docs/gallery/generated/`). A missing gallery is a warning, so
  `mkdocs build --strict` fails until the script has been run.
- **Notebooks** (`notebooks/*.ipynb`): the repository's `notebooks/`, rendered by mkdocs-jupyter
  with their stored outputs. The notebooks are committed without outputs; with
  `JAXROD_DOCS_EXECUTE_NOTEBOOKS=1` each one is first executed at reduced size
  (`JAXROD_NOTEBOOK_FAST=1`) into `build/docs-notebooks/` (cached by content hash) and the
  executed copy is rendered, with each figure shown where the notebook saves it (the notebooks
  close their figures unshown at reduced size).
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import logging
import os
import sys
import tempfile
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.jaxrod")

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "jaxrod"

# (page, title, intro) per group; a private subpackage not listed here goes to "misc".
GROUPS = {
    "bvp": ("BVP engine", "Problems, solvers, solutions and the block-banded linear algebra."),
    "evolution": (
        "Continuation and evolution",
        "Pseudo-arclength continuation and quasi-static evolution in time.",
    ),
    "buckling": (
        "Chapter 2: buckling",
        "The growing rod on a Winkler foundation: linear stability, post-buckling, normal forms, "
        "dynamic stability (thesis Chapter 2).",
    ),
    "morphogenesis": (
        "Chapter 3: morphogenesis",
        "The growing inextensible rod on evolving foundations (thesis Chapter 3).",
    ),
    "straight": (
        "Chapter 4: straight rod",
        "Growth laws, the straight crypt and homeostasis (thesis Chapter 4).",
    ),
    "inverse": ("Inverse problems", "Fitting heterogeneity profiles to observed shapes."),
    "misc": ("Profiles, geometry, plots", "Heterogeneity profiles, geometry helpers and plots."),
}
SUBPACKAGE_GROUP = {
    "_bvp": "bvp",
    "_continuation": "evolution",
    "_evolution": "evolution",
    "_buckling": "buckling",
    "_morphogenesis": "morphogenesis",
    "_straight": "straight",
    "_inverse": "inverse",
}


def public_names(init: Path) -> list[tuple[str, str]]:
    """`(name, source module)` for every `from .mod import X as X` (or `Y as X`, a renamed
    re-export) in `init`, in file order."""
    tree = ast.parse(init.read_text())
    out = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            for alias in node.names:
                if alias.asname and not alias.asname.startswith("_"):
                    out.append((alias.asname, node.module))
    return out


def api_pages() -> dict[str, str]:
    groups: dict[str, list[str]] = {g: [] for g in GROUPS}
    for name, module in public_names(PACKAGE / "__init__.py"):
        groups[SUBPACKAGE_GROUP.get(module.split(".")[0], "misc")].append(name)
    internal = [name for name, _ in public_names(PACKAGE / "internal.py")]

    pages = {}
    index = [
        "# API reference",
        "",
        "Every public name of `jaxrod` (and of `jaxrod.internal`), generated from the "
        "docstrings. Import everything from the top level: `import jaxrod; jaxrod.solve_bvp(...)`"
        "; the private modules (`jaxrod._bvp`, ...) may move between versions.",
        "",
    ]
    for group, names in groups.items():
        title, intro = GROUPS[group]
        if not names:
            continue
        body = [f"# {title}", "", intro, ""]
        body += [f"::: jaxrod.{name}\n" for name in names]
        pages[f"api/{group}.md"] = "\n".join(body)
        index += [f"## [{title}]({group}.md)", "", intro, ""]
        index += [", ".join(f"[`jaxrod.{n}`][]" for n in names), ""]
    body = [
        "# jaxrod.internal",
        "",
        "::: jaxrod.internal\n    options:\n      members: false\n      show_root_heading: false\n",
    ]
    body += [f"::: jaxrod.internal.{name}\n" for name in internal]
    pages["api/internal.md"] = "\n".join(body)
    index += ["## [jaxrod.internal](internal.md)", ""]
    index += [", ".join(f"[`jaxrod.internal.{n}`][]" for n in internal), ""]
    pages["api/index.md"] = "\n".join(index)
    return pages


def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def cli_page() -> str:
    os.environ["COLUMNS"] = "100"  # argparse wraps help text to the terminal width
    sys.path.insert(0, str(ROOT))
    from jaxrod.internal import build_parser

    parser = build_parser()
    parser.prog = "jaxrod"
    lines = [
        "# CLI reference",
        "",
        "Generated at build time from the argparse parsers "
        "([`jaxrod.internal.build_parser`][]), so it is always the `--help` of the installed "
        "version.",
        "",
        "```text",
        parser.format_help().rstrip(),
        "```",
        "",
    ]
    sub = _subparsers(parser)
    helps = {a.dest: a.help for a in (sub._choices_actions if sub else [])}
    for name, p in (sub.choices.items() if sub else []):
        lines += [f"## `jaxrod {name}`", ""]
        if helps.get(name):
            lines += [helps[name], ""]
        lines += ["```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(lines)


def gallery_files(config) -> list[File]:
    src = Path(os.environ.get("JAXROD_GALLERY_DIR", ROOT / "docs" / "gallery" / "generated"))
    if not (src / "index.md").is_file():
        log.warning(
            "no gallery at %s: run `python docs/gallery/make_gallery.py` (add --quick for a "
            "reduced-size one) before `mkdocs build`, or set JAXROD_GALLERY_DIR", src)
        return [File.generated(config, "gallery/index.md",
                               content="# Reproducing the thesis\n\nNot generated.\n")]
    return [
        File.generated(config, f"gallery/{p.name}", abs_src_path=str(p))
        for p in sorted(src.iterdir())
        if p.is_file()
    ]


# Run first in each executed copy, then removed: the notebooks save their figures to files and,
# at reduced size, close them without showing them; this shows each figure where it is saved.
SHOW_SAVED_FIGURES = """\
import io as _io
import matplotlib.figure as _mpl_figure
from IPython.display import Image as _Image, display as _display
_savefig = _mpl_figure.Figure.savefig
def _savefig_and_show(self, *args, **kwargs):
    out = _savefig(self, *args, **kwargs)
    buffer = _io.BytesIO()
    _savefig(self, buffer, format="png", dpi=80, bbox_inches="tight")
    _display(_Image(buffer.getvalue()))
    return out
_mpl_figure.Figure.savefig = _savefig_and_show
"""


def _execute_notebook(path: Path, out_dir: Path) -> None:
    """Execute `path` at reduced size into `out_dir/notebooks/` (cached by its content)."""
    import nbclient
    import nbformat

    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    target = out_dir / "notebooks" / path.name
    stamp = target.with_suffix(".sha256")
    if target.is_file() and stamp.is_file() and stamp.read_text() == digest:
        return
    with tempfile.TemporaryDirectory() as tmp:
        spec_dir = Path(tmp) / "kernels" / "jaxrod-docs"
        spec_dir.mkdir(parents=True)
        spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                "display_name": "jaxrod docs", "language": "python"}
        (spec_dir / "kernel.json").write_text(json.dumps(spec))
        old = dict(os.environ)
        os.environ["JUPYTER_PATH"] = os.pathsep.join([tmp, os.environ.get("JUPYTER_PATH", "")])
        os.environ["JAXROD_NOTEBOOK_FAST"] = "1"
        os.environ["MPLBACKEND"] = "Agg"
        os.environ["JAXROD_FIGURES"] = str(Path(tmp) / "figures")
        try:
            nb = nbformat.read(path, as_version=4)
            nb.cells.insert(0, nbformat.v4.new_code_cell(SHOW_SAVED_FIGURES))
            log.info("executing %s at reduced size (JAXROD_NOTEBOOK_FAST=1)", path.name)
            nbclient.NotebookClient(nb, kernel_name="jaxrod-docs", timeout=1200,
                                    resources={"metadata": {"path": str(path.parent)}}).execute()
            del nb.cells[0]
        finally:
            os.environ.clear()
            os.environ.update(old)
    target.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, target)
    stamp.write_text(digest)


def notebook_files(config) -> list[File]:
    # Real (not generated) files: mkdocs-jupyter reads a notebook from `abs_src_path`, which a
    # generated File does not have. `src_dir` is the repository root, or the executed copies.
    execute = os.environ.get("JAXROD_DOCS_EXECUTE_NOTEBOOKS") == "1"
    executed = ROOT / "build" / "docs-notebooks"
    out = []
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        if execute:
            _execute_notebook(path, executed)
        out.append(File(f"notebooks/{path.name}", str(executed if execute else ROOT),
                        config["site_dir"], config["use_directory_urls"]))
    return out


@event_priority(100)  # before mkdocs-jupyter's on_files, which converts the notebook files
def on_files(files: Files, config) -> Files:
    for uri, content in api_pages().items():
        files.append(File.generated(config, uri, content=content))
    files.append(File.generated(config, "cli.md", content=cli_page()))
    for f in gallery_files(config) + notebook_files(config):
        files.append(f)
    return files
