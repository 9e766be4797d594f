#!/usr/bin/env python3
"""FMI cross-check *results*: run every FMU of the cross-check tree in each importing tool
we have and record the outcome as the cross-check rules ask (docs/fmus/README.md,
"Cross-check").

    python tools/cross_check_results.py [--tree cross-check] [--fmu-dir build/fmus]
                                        [--tool fmpy --tool ecos --tool libcosim]
                                        [--model EmlaPlant ...]

For each model ``<tree>/fmus/2.0/cs/linux64/emla-cosim/0.1.0/<Model>/`` and each tool,
the FMU (``<Model>.fmu`` in that folder, written by ``python build_fmu.py --cross-check``,
or from ``--fmu-dir``) is simulated from ``StartTime`` (0) to ``StopTime`` of
``<Model>_ref.opt`` with the inputs of ``<Model>_in.csv``:

* ``fmpy``: ``fmpy.simulate_fmu`` called as fmpy's own cross-check runner
  (``python -m fmpy.cross_check --simulate``) calls it: ``step_size`` and ``stop_time``
  from the options file, the input file, the reference's variables as outputs; fmpy
  then picks the output interval (the communication step) itself.
* ``ecos``: the ecos CLI (tools/native_host/run_native.py), communication step
  ``StepSize``; values with ecos's 6 decimals.
* ``libcosim``: libcosim (tools/native_host/run_libcosim.py ``--initial-row``),
  communication step ``StepSize``, full precision.

The result (the reference's columns, quoted header) is written to
``<tree>/results/2.0/cs/linux64/<tool>/<version>/emla-cosim/0.1.0/<Model>/<Model>_out.csv``
with a ``README.md`` (how it was run) and the verdict file: ``passed`` if fmpy's
``validate_result`` (the check of fmpy's ``validate_vendor_repo``) finds no problem
against ``<Model>_ref.csv`` between StartTime and StopTime, ``failed`` (with the problem
in the README) otherwise, ``rejected`` if the tool could not run the FMU.  Exit status:
the number of results that did not pass.

fmpy 0.3.32's own runner computes the same fmpy results and passes every entry by its own
measure (tests/test_cross_check.py runs it), but writes its verdict files only together
with a plot that needs plotly (not a dependency here); this script writes them without.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NATIVE = REPO / "tools" / "native_host"
sys.path.insert(0, str(REPO))

TOOLS = ("fmpy", "ecos", "libcosim")
VERDICTS = ("passed", "failed", "rejected")


def tool_id(tool: str) -> tuple[str, str]:
    """(directory name, version) of an importing tool in the results tree."""
    if tool == "fmpy":
        import fmpy

        return "FMPy", fmpy.__version__
    if tool == "ecos":
        return "ecos", _native("run_native").ECOSPY_VERSION
    if tool == "libcosim":
        return "libcosim", _native("run_libcosim").LIBCOSIMPY_VERSION
    raise ValueError(f"tool={tool!r}: expected one of {', '.join(TOOLS)}")


def _native(name: str):
    import importlib.util

    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, NATIVE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _has_inputs(fmu: Path) -> bool:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    return any(v.causality == "input" for v in md.modelVariables)


def _command(tool: str, fmu: Path, in_csv: Path, out_csv: Path, opts: dict) -> list[str]:
    """The command line that runs *fmu* in *tool* (also shown in the README)."""
    if tool == "fmpy":
        return [
            sys.executable,
            "-c",
            _FMPY,
            str(fmu),
            str(in_csv) if _has_inputs(fmu) else "",
            repr(opts["StepSize"]),
            repr(opts["StopTime"]),
            str(out_csv),
        ]
    script = {"ecos": "run_native.py", "libcosim": "run_libcosim.py"}[tool]
    cmd = [
        sys.executable,
        str(NATIVE / script),
        str(fmu),
        "-i",
        str(in_csv),
        "-o",
        str(out_csv),
        "--stop-time",
        repr(opts["StopTime"]),
        "--step",
        repr(opts["StepSize"]),
    ]
    if tool == "libcosim":
        cmd.append("--initial-row")
    return cmd


# fmpy's cross-check runner's simulate(), as a script (fmpy/cross_check/__main__.py)
_FMPY = """
import sys
import fmpy
from fmpy.util import read_csv
fmu, inp, step, stop, out, names = sys.argv[1:]
result = fmpy.simulate_fmu(filename=fmu, validate=False, step_size=float(step),
                           stop_time=float(stop), input=read_csv(inp) if inp else None,
                           output=names.split(","))
with open(out, "w") as fh:
    fh.write(",".join(result.dtype.names) + "\\n")
    for row in result.tolist():
        fh.write(",".join(repr(float(x)) for x in row) + "\\n")
"""


def _run(tool: str, fmu: Path, in_csv: Path, ref_names: list[str], opts: dict, work: Path):
    """(structured result array or None, command shown in the README, error text)."""
    import numpy as np

    raw = work / f"{tool}.csv"
    cmd = _command(tool, fmu, in_csv, raw, opts)
    if tool == "fmpy":
        cmd.append(",".join(ref_names))
    r = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=1800)
    shown = _shown(cmd, fmu, in_csv, raw)
    if r.returncode != 0 or not raw.is_file():
        return None, shown, (r.stdout + r.stderr).strip()[-2000:]
    data = np.genfromtxt(
        raw, delimiter=",", names=True, deletechars="", dtype=None, encoding="utf-8"
    )
    missing = [n for n in ["time", *ref_names] if n not in data.dtype.names]
    if missing:
        return None, shown, f"no column(s) {missing} in the tool's output"
    columns = [data[n].astype(float) for n in ["time", *ref_names]]
    return np.rec.fromarrays(columns, names=["time", *ref_names]), shown, ""


def _shown(cmd: list[str], fmu: Path, in_csv: Path, raw: Path) -> str:
    """The command with the machine's paths replaced by the tree's file names."""
    out = []
    for part in cmd:
        if part == sys.executable:
            part = "python"
        elif part.startswith(str(NATIVE)):
            part = "tools/native_host/" + Path(part).name
        elif part == str(fmu):
            part = fmu.name
        elif part == str(in_csv):
            part = in_csv.name
        elif part == str(raw):
            part = "out.csv"
        elif part == _FMPY:
            part = "<fmpy-runner-simulate>"
        out.append(part)
    return " ".join(out)


def _write_out_csv(path: Path, result, raw_text: dict) -> None:
    """``<Model>_out.csv``: quoted header, the tool's values as it wrote them."""
    names = result.dtype.names
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(f'"{n}"' for n in names) + "\n")
        for k in range(len(result)):
            fh.write(",".join(raw_text[n][k] for n in names) + "\n")


def _raw_columns(raw: Path, names) -> dict[str, list[str]]:
    import csv

    with open(raw, newline="") as fh:
        rows = list(csv.reader(fh))
    header = [h.strip().strip('"') for h in rows[0]]
    idx = {n: header.index(n) for n in names}
    return {n: [r[idx[n]].strip() for r in rows[1:] if r] for n in names}


def model_dirs(tree: Path) -> list[Path]:
    from fmu_build.cross_check_tree import CROSS_CHECK_CASES, cross_check_model_dir

    return [cross_check_model_dir(tree, c.model) for c in CROSS_CHECK_CASES]


def results_dir(tree: Path, tool: str, model: str) -> Path:
    from fmu_build.cross_check_tree import CROSS_CHECK_PLATFORM, CROSS_CHECK_TOOL

    name, version = tool_id(tool)
    return (
        tree
        / "results"
        / "2.0"
        / "cs"
        / CROSS_CHECK_PLATFORM
        / name
        / version
        / CROSS_CHECK_TOOL[0]
        / CROSS_CHECK_TOOL[1]
        / model
    )


def run_one(tree: Path, mdir: Path, tool: str, fmu_dir: Path | None = None) -> str:
    """Run one model in one tool, write its results folder; return the verdict."""
    from fmpy.cross_check import validate_result
    from fmpy.cross_check.validate_vendor_repo import read_csv
    from fmpy.util import read_ref_opt_file

    model = mdir.name
    fmu = mdir / f"{model}.fmu"
    if not fmu.is_file() and fmu_dir is not None:
        fmu = Path(fmu_dir) / f"{model}.fmu"
    if not fmu.is_file():
        raise FileNotFoundError(
            f"{mdir / (model + '.fmu')} not found (python build_fmu.py "
            "--cross-check copies the FMUs into the tree)"
        )
    opts = read_ref_opt_file(str(mdir / f"{model}_ref.opt"))
    reference = read_csv(str(mdir / f"{model}_ref.csv"))
    ref_names = list(reference.dtype.names[1:])
    out_dir = results_dir(tree, tool, model)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in (*VERDICTS, f"{model}_out.csv"):
        (out_dir / name).unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"xc_{tool}_") as tmp:
        work = Path(tmp)
        # the tool gets its own copies: nothing of the run lands in the tree
        shutil.copyfile(fmu, work / fmu.name)
        shutil.copyfile(mdir / f"{model}_in.csv", work / f"{model}_in.csv")
        result, shown, error = _run(
            tool, work / fmu.name, work / f"{model}_in.csv", ref_names, opts, work
        )
        if result is None:
            verdict, problem = "rejected", error
        else:
            out_csv = out_dir / f"{model}_out.csv"
            _write_out_csv(out_csv, result, _raw_columns(work / f"{tool}.csv", result.dtype.names))
            # the file written is the file validated
            problem = validate_result(
                result=read_csv(str(out_csv)),
                reference=reference,
                t_start=opts["StartTime"],
                t_stop=opts["StopTime"],
            )
            verdict = "failed" if problem else "passed"
    (out_dir / verdict).write_text("")
    (out_dir / "README.md").write_text(_readme(tool, model, opts, shown, verdict, problem))
    return verdict


def _readme(tool, model, opts, shown, verdict, problem) -> str:
    name, version = tool_id(tool)
    how = {
        "fmpy": "fmpy's `simulate_fmu` as fmpy's cross-check runner calls it (step_size and "
        "stop_time from the options file, the input file, the reference's variables "
        "as outputs; fmpy chooses the output interval = communication step)",
        "ecos": "the ecos command-line host through tools/native_host/run_native.py "
        "(ecos writes 6 decimals)",
        "libcosim": "libcosim through tools/native_host/run_libcosim.py (full precision; "
        "the t=0 row from a time-series observer)",
    }[tool]
    text = f"""# {model} imported with {name} {version}

Run by `python tools/cross_check_results.py` of the emla-cosim repository: {how}, from
StartTime {opts["StartTime"]!r} to StopTime {opts["StopTime"]!r}, StepSize
{opts["StepSize"]!r}, inputs from `{model}_in.csv`:

    {shown}

Validated with fmpy's `validate_result` against `{model}_ref.csv` (the check of fmpy's
`validate_vendor_repo`): **{verdict}**.
"""
    if problem:
        text += f"\nProblem: {problem}\n"
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--tree",
        default=str(REPO / "cross-check"),
        help="root of the cross-check tree (default: cross-check/)",
    )
    ap.add_argument("--fmu-dir", help="where to take FMUs missing from the tree")
    ap.add_argument(
        "--tool", action="append", choices=TOOLS, help="importing tool (repeatable; default: all)"
    )
    ap.add_argument("--model", action="append", help="model (repeatable; default: all)")
    args = ap.parse_args(argv)
    tree = Path(args.tree)
    bad = 0
    dirs = model_dirs(tree)
    unknown = set(args.model or ()) - {d.name for d in dirs}
    if unknown:
        ap.error(f"unknown model(s) {sorted(unknown)}; known: {[d.name for d in dirs]}")
    for mdir in dirs:
        if args.model and mdir.name not in args.model:
            continue
        for tool in args.tool or TOOLS:
            verdict = run_one(tree, mdir, tool, args.fmu_dir and Path(args.fmu_dir))
            print(f"{tool:9s} {mdir.name:18s} {verdict}")
            bad += verdict != "passed"
    return bad


if __name__ == "__main__":
    sys.exit(main())
