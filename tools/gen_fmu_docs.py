#!/usr/bin/env python3
"""Generate the variable tables of docs/fmus/<Model>.md from the FMUs' Var tables.

    python tools/gen_fmu_docs.py            # rewrite the generated blocks in place
    python tools/gen_fmu_docs.py --check    # exit 1 if a page is out of date

Each page keeps its hand-written text; only the block between
``<!-- BEGIN GENERATED: variables -->`` and ``<!-- END GENERATED: variables -->`` is
replaced (a page without the markers gets the block appended).  The tables come from the
same ``TABLE`` that the slave registers and the build (fmu_build) uses for the modelDescription,
so the documented interface is the built one.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from fmu_build import registry
from fmu_src.vartable import effective_initial

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "fmus"
BEGIN = "<!-- BEGIN GENERATED: variables (tools/gen_fmu_docs.py) -->"
END = "<!-- END GENERATED: variables -->"

#: (model = slave class = FMU name, module of its slave script), from the registry
MODELS = tuple((e.model, Path(e.script).stem) for e in registry.FMUS)


def load_table(module: str):
    return importlib.import_module(f"fmu_src.{module}").TABLE


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"`{value}`" if value else '`""`'
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def render(table) -> str:
    """Markdown tables (inputs, outputs, parameters) for one Var table."""
    inputs = [v for v in table if v.causality == "input"]
    outputs = [v for v in table if v.causality == "output"]
    params = [v for v in table if v.causality == "parameter"]
    vr = {v.name: i for i, v in enumerate(table)}
    lines = [BEGIN, ""]
    lines.append(
        f"{len(inputs)} inputs, {len(outputs)} outputs, {len(params)} parameters "
        "(value reference = row order of the table in the script, starting at 0)."
    )
    if inputs:
        lines += [
            "",
            "### Inputs",
            "",
            "| name | vr | type | start | unit | description |",
            "|---|---|---|---|---|---|",
        ]
        for v in inputs:
            lines.append(
                f"| `{v.name}` | {vr[v.name]} | {v.type} | {_cell(v.start)} | {v.unit or ''} "
                f"| {_escape(v.description)} |"
            )
    if outputs:
        lines += [
            "",
            "### Outputs",
            "",
            "| name | vr | type | variability | unit | depends directly on | description |",
            "|---|---|---|---|---|---|---|",
        ]
        for v in outputs:
            if v.depends_on is None:
                deps = "all inputs"
            elif not v.depends_on:
                deps = "- (no feedthrough)"
            else:
                deps = ", ".join(f"`{d}`" for d in v.depends_on)
            lines.append(
                f"| `{v.name}` | {vr[v.name]} | {v.type} | {v.variability} | {v.unit or ''} "
                f"| {deps} | {_escape(v.description)} |"
            )
    if params:
        lines += [
            "",
            "### Parameters",
            "",
            'All `causality="parameter"`, `variability="fixed"`, `initial="exact"`: set '
            "them before `fmi2ExitInitializationMode`.",
            "",
            "| name | vr | type | start | unit | min | max | description |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for v in params:
            assert effective_initial(v) == "exact"
            lines.append(
                f"| `{v.name}` | {vr[v.name]} | {v.type} | {_cell(v.start)} | {v.unit or ''} "
                f"| {_cell(v.min)} | {_cell(v.max)} | {_escape(v.description)} |"
            )
    lines += ["", END]
    return "\n".join(lines) + "\n"


def update_page(text: str, block: str) -> str:
    if BEGIN in text and END in text:
        head, _, rest = text.partition(BEGIN)
        _, _, tail = rest.partition(END)
        return head + block.rstrip("\n") + tail
    return text.rstrip("\n") + "\n\n## Variables\n\n" + block


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="fail if a page is out of date")
    args = ap.parse_args(argv)
    stale = []
    for model, module in MODELS:
        page = DOCS / f"{model}.md"
        old = page.read_text() if page.exists() else f"# {model}\n"
        new = update_page(old, render(load_table(module)))
        if new != old:
            if args.check:
                stale.append(str(page.relative_to(REPO)))
            else:
                page.parent.mkdir(parents=True, exist_ok=True)
                page.write_text(new)
                print(f"wrote {page.relative_to(REPO)}")
    if stale:
        print("out of date (run python tools/gen_fmu_docs.py):", ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
