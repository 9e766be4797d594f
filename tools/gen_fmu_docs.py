#!/usr/bin/env python3
"""Generate the variable tables of docs/fmus/<Model>.md from the FMUs' Var tables and
the parameter tables of docs/parameters.md from the parameter dataclasses.

    python tools/gen_fmu_docs.py            # rewrite the generated blocks in place
    python tools/gen_fmu_docs.py --check    # exit 1 if a page is out of date

Each page keeps its hand-written text; only the block between
``<!-- BEGIN GENERATED: variables -->`` and ``<!-- END GENERATED: variables -->`` is
replaced (a page without the markers gets the block appended).  The tables come from the
same ``TABLE`` that the slave registers and the build (fmu_build) uses for the modelDescription,
so the documented interface is the built one.  docs/parameters.md has one block per
parameter dataclass (``<!-- BEGIN GENERATED: parameters <Class> -->``), rendered from the
fields' ``emla_spec.paramspec.param`` declarations, the same the validation and the FMU
parameters use.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from emla_spec import registry
from fmu_src.vartable import effective_initial

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "fmus"
BEGIN = "<!-- BEGIN GENERATED: variables (tools/gen_fmu_docs.py) -->"
END = "<!-- END GENERATED: variables -->"


def models() -> tuple[tuple[str, str], ...]:
    """(model = slave class = FMU name, module of its slave script) of every registered FMU,
    read from the registry when called (a registration after import is seen)."""
    return tuple((e.model, Path(e.script).stem) for e in registry.FMUS)


PARAMETERS_PAGE = REPO / "docs" / "parameters.md"


def parameter_classes() -> tuple[str, ...]:
    """The registry FMUs whose parameter dataclass docs/parameters.md documents."""
    return tuple(e.model for e in registry.FMUS if e.parameters is not None)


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


def _bounds(meta) -> str:
    rule = meta["bounds"]
    if rule is None:
        return ""
    return rule.rpartition(", ")[2] if rule.startswith(">= 0, ") else rule


def render_parameters(cls) -> str:
    """The parameter table of one dataclass: default, unit, bounds, FMI min/max,
    description and source of every field."""
    from dataclasses import fields

    name = cls.__name__
    lines = [
        parameters_begin(name),
        "",
        "| field | default | unit | bounds | FMI min | FMI max | description | source |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in fields(cls):
        m = f.metadata
        lines.append(
            f"| `{f.name}` | {_cell(f.default)} | {m['unit'] or ''} | {_escape(_bounds(m))} "
            f"| {_cell(m['min'])} | {_cell(m['max'])} | {_escape(m['description'])} "
            f"| {_escape(m['source'])} |"
        )
    lines += ["", parameters_end(name)]
    return "\n".join(lines) + "\n"


def parameters_begin(name: str) -> str:
    return f"<!-- BEGIN GENERATED: parameters {name} (tools/gen_fmu_docs.py) -->"


def parameters_end(name: str) -> str:
    return f"<!-- END GENERATED: parameters {name} -->"


def update_page(
    text: str, block: str, begin: str = BEGIN, end: str = END, heading: str = "Variables"
) -> str:
    if begin in text and end in text:
        head, _, rest = text.partition(begin)
        _, _, tail = rest.partition(end)
        return head + block.rstrip("\n") + tail
    return text.rstrip("\n") + f"\n\n## {heading}\n\n" + block


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="fail if a page is out of date")
    args = ap.parse_args(argv)
    stale = []
    pages = []
    for model, module in models():
        page = DOCS / f"{model}.md"
        old = page.read_text() if page.exists() else f"# {model}\n"
        pages.append((page, old, update_page(old, render(load_table(module)))))
    old = new = PARAMETERS_PAGE.read_text()
    for model in parameter_classes():
        cls = registry.parameters_class(model)
        new = update_page(
            new,
            render_parameters(cls),
            parameters_begin(cls.__name__),
            parameters_end(cls.__name__),
            f"{cls.__name__} fields",
        )
    pages.append((PARAMETERS_PAGE, old, new))
    for page, old, new in pages:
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
