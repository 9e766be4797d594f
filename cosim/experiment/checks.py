"""``emla-cosim check``: every scenario run and judged, one verdict each, and CI reports.

Each scenario (or SSP archive) is loaded, then run controller by controller, each run
supervised (``cosim.engine.isolation``: a user's FMU in a child process, ``--timeout`` per run).
Every run gets a verdict, printed as it is known:

* ``PASS``: the run reached its stop time and every criterion holds;
* ``FAIL``: the run finished and a criterion does not hold (measured value and limit);
* ``ERROR``: the scenario cannot be loaded, or the run did not finish (an FMU error, a
  crash, ``exit()`` inside an FMU, the wall-clock limit), with the reason.  A run that did
  not finish never passes.

One bad scenario does not stop the others.  The exit status is the worst verdict: 0 all
passed, 1 a criterion failed, 2 an error; Ctrl-C stops at once with 130 (the report so
far is still written).

``--junit-xml FILE`` writes the verdicts as JUnit XML, the format CI dashboards read
(GitLab, Jenkins, GitHub test reporters): a ``testsuite`` per scenario file, and in it a
``testcase`` per controller run (``name="run"``) and per criterion of that run
(``name`` the criterion, ``classname`` "<scenario>.<controller>"), each with the run's
duration as ``time`` and, for a criterion, ``measured`` and ``limit`` properties.  Under
``GITHUB_ACTIONS=true`` every FAIL and ERROR is also printed as an ``::error`` workflow
command naming the scenario file, so it shows as an annotation on the run.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.base.errors import CosimError, RunInterrupted, SimulationAborted
from cosim.base.fsio import atomic_write, check_output_dir, write_text
from cosim.engine.supervision import from_args
from cosim.experiment.byo import applicable_criteria, run_ssp
from cosim.experiment.runner import run_one
from cosim.results.recording import formats_of

PASS, FAIL, ERROR, SKIPPED = "pass", "fail", "error", "skipped"
_RANK = {PASS: 0, SKIPPED: 0, FAIL: 1, ERROR: 2}


@dataclass
class Case:
    """One JUnit testcase: a run (``name="run"``) or one criterion of a run."""

    suite: str  # the scenario file as given
    classname: str  # "<scenario>.<controller>"
    name: str  # "run" or the criterion
    status: str = PASS
    message: str = ""
    seconds: float = 0.0
    properties: dict = field(default_factory=dict)


def non_finite(rec) -> list:
    """The channels of ``rec`` with a NaN or infinite value."""
    return [n for n in rec.names if not np.all(np.isfinite(rec[n]))]


def exit_status(cases) -> int:
    return max((_RANK[c.status] for c in cases), default=0)


def run_checks(args, *, load_scenario, load_ssp, is_ssp, ensure_fmus, labels) -> list:
    """Load every scenario of ``args.scenarios``, run and judge each; print the verdicts;
    return the cases (``--junit-xml`` written, also on Ctrl-C)."""

    supervision = from_args(args)
    cases: list[Case] = []
    try:
        loaded = []
        for path in args.scenarios:
            t0 = time.perf_counter()
            try:
                item = (
                    load_ssp(path, step_size=args.step_size, algorithm=args.algorithm)
                    if is_ssp(path)
                    else load_scenario(path)
                )
                if not is_ssp(path) and getattr(args, "extra_delay", None) is not None:
                    item.set_extra_delay(args.extra_delay)  # --extra-delay, checked here
            except (CosimError, ValueError, OSError, RecursionError) as exc:
                _error(
                    cases,
                    path,
                    _stem(path),
                    "load",
                    f"cannot be loaded: {_text(exc)}",
                    time.perf_counter() - t0,
                )
                continue
            loaded.append((path, item))
        if args.out is not None:
            check_output_dir(args.out, "--out")
        fmu_dir = None
        if any(not is_ssp(p) for p, _ in loaded):
            fmu_dir = ensure_fmus(args.fmu_dir, quiet=True)
        for i, (path, item) in enumerate(loaded):
            try:
                if is_ssp(path):
                    _check_ssp(cases, path, item, args, supervision)
                else:
                    if args.algorithm is not None:
                        item.algorithm = args.algorithm
                    _check_scenario(cases, path, item, fmu_dir, args, supervision, labels)
            except (RunInterrupted, KeyboardInterrupt):  # the report says what was not run
                for later, _ in loaded[i + 1 :]:
                    cases.append(
                        Case(
                            str(later),
                            _stem(later),
                            "run",
                            SKIPPED,
                            "not run: check was interrupted",
                        )
                    )
                raise
    finally:
        if getattr(args, "junit_xml", None) is not None:
            write_junit(cases, args.junit_xml)
        if os.environ.get("GITHUB_ACTIONS") == "true":
            for c in cases:
                if c.status in (FAIL, ERROR):
                    print(github_annotation(c), flush=True)
    return cases


def _stem(path) -> str:
    return Path(path).stem


def _text(exc) -> str:
    if isinstance(exc, OSError) and not isinstance(exc, CosimError):
        return f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": ")
    return str(exc)


def _kept(exc) -> str:
    rec = getattr(exc, "result", None)
    if rec is None:
        return ""
    saved = getattr(rec, "saved", None)
    where = ("saved: " + ", ".join(str(p) for p in saved)) if saved else "not saved (no --out)"
    return f"; {len(rec)} rows recorded, {where}"


def _error(cases, path, classname, name, message, seconds, label=None) -> None:
    cases.append(Case(str(path), classname, name, ERROR, message, seconds))
    print(f"ERROR {path}" + (f" [{label}]" if label else "") + f": {message}", flush=True)


def _interrupted(cases, path, classname, exc, seconds) -> None:
    """The run a signal stopped, in the report (an error: it did not finish)."""
    what = f": {_text(exc)}{_kept(exc)}" if isinstance(exc, RunInterrupted) else ""
    cases.append(Case(str(path), classname, "run", ERROR, f"interrupted{what}", seconds))


def _check_scenario(cases, path, scn, fmu_dir, args, supervision, labels) -> None:

    summary = {}
    for c in scn.controllers:
        label = labels.get(c, c)
        cls = f"{scn.name}.{c}"
        t0 = time.perf_counter()
        try:
            _rec, figs = run_one(
                scn,
                c,
                fmu_dir,
                args.out,
                progress=False,
                supervision=supervision,
                # NPZ float32, or float64 with --full-precision; --deflate
                formats=formats_of(
                    full_precision=getattr(args, "full_precision", False),
                    deflate=getattr(args, "deflate", False),
                ),
            )
        except (RunInterrupted, KeyboardInterrupt) as exc:
            _interrupted(cases, path, cls, exc, time.perf_counter() - t0)
            raise
        except (SimulationAborted, CosimError, ValueError, OSError, RecursionError) as exc:
            _error(
                cases,
                path,
                cls,
                "run",
                f"the run did not finish: {_text(exc)}{_kept(exc)}",
                time.perf_counter() - t0,
                label,
            )
            continue
        seconds = time.perf_counter() - t0
        criteria = scn.criteria_for(c)
        if "unavailable" in figs:
            criteria, figs["criteria_not_applied"] = applicable_criteria(figs, criteria)
        cases.append(Case(str(path), cls, "run", PASS, "", seconds, {"simulated_s": scn.duration}))
        failed = []
        for key, bound in criteria.items():
            val = figs.get(key)
            ok = isinstance(val, (int, float)) and val <= bound
            msg = (
                ""
                if ok
                else (
                    f"{key} = {val:.6g} exceeds the bound {bound:.6g}"
                    if isinstance(val, (int, float))
                    else f"{key} missing"
                )
            )
            cases.append(
                Case(
                    str(path),
                    cls,
                    key,
                    PASS if ok else FAIL,
                    msg,
                    seconds,
                    {"measured": val, "limit": bound},
                )
            )
            if not ok:
                failed.append(msg)
        for note in figs.get("criteria_not_applied", ()):
            cases.append(Case(str(path), cls, note.partition(" ")[0], SKIPPED, note, seconds))
        if failed:
            print(f"FAIL {path} [{label}]: " + "; ".join(failed), flush=True)
        else:
            n_not = len(figs.get("criteria_not_applied", ()))
            print(
                f"PASS {path} [{label}] ({len(criteria)} criteria"
                + (f"; {n_not} not applied" if n_not else "")
                + ")",
                flush=True,
            )
        for note in figs.get("criteria_not_applied", ()):
            print(f"  {note}")
        if "constraint_events" in figs and all(
            f"peak_e{j}_over_rho{j}" in figs for j in (1, 2, 3, 4)
        ):
            print(
                f"  {label}: constraint events {figs['constraint_events']} (the law's own "
                f"e_j; on the tracking errors {figs.get('tracking_events', '-')}), peak "
                + ", ".join(
                    f"|e{j}|/rho{j} {figs[f'peak_e{j}_over_rho{j}']:.3g}" for j in (1, 2, 3, 4)
                )
            )
        summary[c] = {"metrics": figs, "failed_criteria": failed}
    if args.out is not None and summary:
        write_text(
            Path(args.out) / f"{scn.name}_metrics.json",
            json.dumps(summary, indent=2, default=float),
        )


def _check_ssp(cases, path, ssp, args, supervision) -> None:
    """An SSP archive passes when it runs to its stop time with every signal finite."""

    cls = f"{_stem(path)}.system"
    t0 = time.perf_counter()
    try:
        rec, _figs, _ = run_ssp(
            ssp,
            args.out,
            duration=args.stop_time,
            progress=False,
            plots=False,
            supervision=supervision,
        )
    except (RunInterrupted, KeyboardInterrupt) as exc:
        _interrupted(cases, path, cls, exc, time.perf_counter() - t0)
        raise
    except (SimulationAborted, CosimError, ValueError, OSError) as exc:
        _error(
            cases,
            path,
            cls,
            "run",
            f"the run did not finish: {_text(exc)}{_kept(exc)}",
            time.perf_counter() - t0,
        )
        return
    seconds = time.perf_counter() - t0
    simulated = rec.meta["n_steps"] * ssp.system.step_size
    cases.append(Case(str(path), cls, "run", PASS, "", seconds, {"simulated_s": simulated}))
    bad = non_finite(rec)
    if bad:
        msg = f"non-finite values in {', '.join(bad)}"
        cases.append(
            Case(
                str(path),
                cls,
                "finite_signals",
                FAIL,
                msg,
                seconds,
                {"measured": len(bad), "limit": 0},
            )
        )
        print(f"FAIL {path}: {msg}", flush=True)
        return
    cases.append(
        Case(str(path), cls, "finite_signals", PASS, "", seconds, {"measured": 0, "limit": 0})
    )
    print(f"PASS {path} (ran {simulated:g} s, {len(rec.names) - 1} signals finite)", flush=True)


# --- reports ------------------------------------------------------------------------


def _num(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    return repr(float(v)) if math.isfinite(v) else str(float(v))


def junit_tree(cases) -> ET.Element:
    """The JUnit XML of ``cases`` (the schema of Jenkins' JUnit plugin / Ant's junit task:
    testsuites > testsuite > testcase with properties, failure, error, skipped)."""
    root = ET.Element("testsuites", name="emla-cosim check")
    suites: dict = {}
    for c in cases:
        suites.setdefault(c.suite, []).append(c)
    totals = dict(tests=0, failures=0, errors=0, skipped=0, time=0.0)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    for suite, items in suites.items():
        counts = dict(
            tests=len(items),
            failures=sum(c.status == FAIL for c in items),
            errors=sum(c.status == ERROR for c in items),
            skipped=sum(c.status == SKIPPED for c in items),
        )
        runs: dict[str, float] = {}
        for c in items:  # one run's duration counts once in the suite's time
            runs[c.classname] = max(runs.get(c.classname, 0.0), c.seconds)
        seconds = sum(runs.values())
        ts = ET.SubElement(
            root,
            "testsuite",
            {
                "name": suite,
                "timestamp": stamp,
                "time": f"{seconds:.3f}",
                **{k: str(v) for k, v in counts.items()},
            },
        )
        for k in ("tests", "failures", "errors", "skipped"):
            totals[k] += counts[k]
        totals["time"] += seconds
        for c in items:
            tc = ET.SubElement(
                ts,
                "testcase",
                classname=c.classname,
                name=c.name,
                time=f"{c.seconds:.3f}",
                file=suite,
            )
            if c.properties:
                props = ET.SubElement(tc, "properties")
                for k, v in c.properties.items():
                    ET.SubElement(props, "property", name=k, value=_num(v))
            if c.status == FAIL:
                ET.SubElement(tc, "failure", message=c.message, type="criterion").text = c.message
            elif c.status == ERROR:
                ET.SubElement(tc, "error", message=c.message, type="run").text = c.message
            elif c.status == SKIPPED:
                ET.SubElement(tc, "skipped", message=c.message)
    for k in ("tests", "failures", "errors", "skipped"):
        root.set(k, str(totals[k]))
    root.set("time", f"{totals['time']:.3f}")
    for el in root.iter():  # names and messages come from files and FMUs: any character
        el.attrib = {k: visible(v, keep="\n\t") for k, v in el.attrib.items()}
        if el.text is not None:
            el.text = visible(el.text, keep="\n\t")
    return root


#: characters no report may carry raw: C0 and C1 controls (ANSI colour codes among them),
#: DEL, lone surrogates (a file name's undecodable bytes), the non-characters U+FFFE/FFFF
_HIDDEN = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")


def visible(text: str, keep: str = "") -> str:
    """*text* with each control character (except those of *keep*) written as ``\\xNN``
    (``\\uNNNN`` above 0xFF): what JUnit XML and CI annotations can carry, and readable."""

    def sub(m: re.Match) -> str:
        ch = m.group()
        if ch in keep:
            return ch
        return f"\\x{ord(ch):02x}" if ord(ch) < 0x100 else f"\\u{ord(ch):04x}"

    return _HIDDEN.sub(sub, text)


def write_junit(cases, path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise CosimError(f"--junit-xml {path}: is a folder; give the report's file name")
    check_output_dir(path.parent if str(path.parent) else Path("."), "--junit-xml folder")
    root = junit_tree(cases)
    ET.indent(root, space="  ")
    with atomic_write(path, "wb") as fh:
        fh.write(ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n")
    return path


def _escape_data(text: str) -> str:
    text = text.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")
    return visible(text)


def _escape_property(text: str) -> str:
    return _escape_data(text).replace(":", "%3A").replace(",", "%2C")


def github_annotation(case: Case) -> str:
    """The GitHub Actions ``::error`` workflow command of a FAIL or ERROR."""
    verdict = "FAIL" if case.status == FAIL else "ERROR"
    title = f"{verdict} {case.classname} {case.name}"
    return (
        f"::error file={_escape_property(case.suite)},title={_escape_property(title)}::"
        f"{_escape_data(case.message)}"
    )


def main_check(args, **hooks) -> int:
    """``cmd_check``'s body: the exit status of the worst verdict."""
    cases = run_checks(args, **hooks)
    n = {
        s: sum(c.status == s for c in cases if c.name == "run" or c.status != PASS)
        for s in (FAIL, ERROR)
    }
    runs = [c for c in cases if c.name in ("run", "load")]
    if len(runs) > 1:
        print(
            f"{len(runs)} runs: {sum(c.status == PASS for c in runs)} finished, "
            f"{n[ERROR]} with an error; {n[FAIL]} criteria failed",
            file=sys.stderr,
        )
    return exit_status(cases)
