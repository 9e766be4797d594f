"""``documentation/index.html`` of an FMU, generated from its variable table and its
post-processed modelDescription.xml (value references, DefaultExperiment, capabilities).

Standard library only, deterministic (no date, no absolute path): the same sources give
the same page, so the FMU stays byte-identical across builds (docs/fmi-build.md,
"Reproducible builds")."""

from __future__ import annotations

import html
import xml.etree.ElementTree as ET
from collections.abc import Sequence

from fmu_src.vartable import Var, effective_initial

#: what every page says about running the FMU (docs/fmus/README.md, "Requirements")
REQUIREMENTS = (
    "A pythonfmu FMU: the binary runs the Python sources in <code>resources/</code> in the "
    "Python interpreter of the importing process, which must be <b>CPython 3.10 to 3.13</b> "
    "with the project's dependencies.  A Python host (fmpy, libcosimpy) has its libpython "
    "loaded already.  In a native host the binary the project builds (the default) finds "
    "and loads a shared libpython itself (<code>$PYTHONFMU_LIBPYTHON</code>, else that of "
    "<code>python3</code> on PATH) and runs from any folder; pythonfmu 0.7.0's stock "
    "binary (<code>--bridge stock</code>) needs it preloaded, e.g. "
    "<code>LD_PRELOAD=$(python3 -c 'import sysconfig, os; print(os.path.join("
    'sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")))\')'
    "</code>, and must be extracted under a path of ASCII letters, digits, spaces and "
    "<code>_ . - ~ /</code>.  The linux64 binary needs glibc &ge; 2.32 and the libstdc++ "
    "of the machine that built it (the stock one GLIBCXX_3.4.30: GCC 12; Debian 12, Ubuntu "
    "22.04, RHEL 9 or newer); the win64 binary is pythonfmu's stock one and is not tested; "
    "there is no darwin64 binary."
)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return html.escape(str(value))


def render_index(
    model_description: bytes, table: Sequence[Var], requirements: str = REQUIREMENTS
) -> bytes:
    """The page for the FMU whose (final) modelDescription.xml is *model_description*
    (FMI 2.0's ScalarVariables or FMI 3.0's typed variables)."""
    root = ET.fromstring(model_description)
    name = root.get("modelName", "")
    vr = {
        sv.get("name"): sv.get("valueReference")
        for sv in root.find("ModelVariables")  # type: ignore[union-attr]
    }
    causality = {
        sv.get("name"): sv.get("causality")
        for sv in root.find("ModelVariables")  # type: ignore[union-attr]
    }
    token_name, token = (
        ("instantiation token", root.get("instantiationToken", ""))
        if root.get("fmiVersion") == "3.0"
        else ("GUID", root.get("guid", ""))
    )
    de = root.find("DefaultExperiment")
    cs = root.find("CoSimulation")
    units = root.find("UnitDefinitions")
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{html.escape(name)}</title>",
        "<style>body{font-family:sans-serif;max-width:75em;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;"
        "text-align:left;vertical-align:top}th{background:#eee}</style>",
        "</head>",
        "<body>",
        f"<h1>{html.escape(name)}</h1>",
        f"<p>{html.escape(root.get('description', ''))}</p>",
        "<p>FMI " + html.escape(root.get("fmiVersion", "")) + " co-simulation, "
        f"version {html.escape(root.get('version', ''))}, author "
        f"{html.escape(root.get('author', ''))}, {token_name} <code>"
        f"{html.escape(token)}</code>.</p>",
        "<h2>Requirements</h2>",
        f"<p>{requirements}</p>",
    ]
    if de is not None:
        out.append(
            "<h2>Default experiment</h2><p>"
            + ", ".join(f"{html.escape(k)} = {html.escape(v)} s" for k, v in de.attrib.items())
            + "</p>"
        )
    if cs is not None:
        flags = [k for k, v in cs.attrib.items() if v in ("true", "false")]
        out.append(
            "<h2>Capabilities</h2><ul>"
            # (k is one of cs's attributes: cs.get(k) is a str)
            + "".join(f"<li>{html.escape(k)} = {html.escape(cs.get(k))}</li>" for k in flags)  # type: ignore[arg-type]
            + "</ul>"
        )
    out += [
        "<h2>Variables</h2>",
        "<table>",
        "<tr><th>value reference</th><th>name</th><th>causality</th><th>variability</th>"
        "<th>type</th><th>initial</th><th>start</th><th>unit</th><th>min</th><th>max</th>"
        "<th>direct dependencies</th><th>description</th></tr>",
    ]
    for v in table:
        deps = (
            ""
            if v.depends_on is None or v.causality != "output"
            else (", ".join(v.depends_on) or "none")
        )
        out.append(
            "<tr>"
            + "".join(
                f"<td>{c}</td>"
                for c in (
                    _cell(vr.get(v.name)),
                    f"<code>{html.escape(v.name)}</code>",
                    causality.get(v.name) or v.causality,
                    v.variability,
                    v.type,
                    ("" if causality.get(v.name) == "independent" else _cell(effective_initial(v))),
                    _cell(v.start),
                    _cell(v.unit),
                    _cell(v.min),
                    _cell(v.max),
                    html.escape(deps),
                    html.escape(v.description),
                )
            )
            + "</tr>"
        )
    out.append("</table>")
    if units is not None:
        out += ["<h2>Units</h2>", "<table>", "<tr><th>unit</th><th>SI base units</th></tr>"]
        for u in units.findall("Unit"):
            base = u.find("BaseUnit")
            exps = " ".join(
                f"{k}^{e}" for k, e in (base.attrib.items() if base is not None else ())
            )
            out.append(
                f"<tr><td>{html.escape(u.get('name'))}</td>"  # type: ignore[arg-type]  # has a name
                f"<td>{html.escape(exps) or 'dimensionless'}</td></tr>"
            )
        out.append("</table>")
    out += ["</body>", "</html>", ""]
    return "\n".join(out).encode("utf-8")
