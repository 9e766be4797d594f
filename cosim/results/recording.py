"""Recorded co-simulation results: columns by name, CSV (cross-check style) and NPZ files.

CSV: the FMI cross-check result format: a header line ``"time","comp.var",...`` and one
comma-separated row per recorded step, full double precision (repr).  NPZ: the compact
binary form, numpy's zip of ``.npy`` arrays, stored (what ``numpy.savez`` writes) or
deflated at a zlib level (``numpy.savez_compressed``'s form); the default level
``NPZ_COMPRESSION_LEVEL`` is chosen by measurement (docs/benchmarks.md, "Recordings");
``numpy.load`` reads either as any NPZ:

* ``"npz"`` (the default): ``data`` float32 rows x columns, ``time`` the time column as
  float64 (float32 cannot hold t = k * 1 ms exactly beyond a few seconds: 330 s needs 19
  bits for the step index plus the fraction), ``names``, the run facts as JSON in
  ``meta`` (with ``"npz_precision": "float32"``).  float32 keeps 24 bits: a relative
  error of at most 6e-8 (x to 0.1 um at 1.5 m, i_q to 5 uA at 87 A), far below the
  sensors' noise and quantization, enough for plots and the paper's figures, which are
  computed from the run in memory before it is saved;
* ``"npz64"`` (``--full-precision``): ``data`` float64, as the run had it: for anything
  that recomputes the control law or compares runs bit for bit from the files.

``Recording.load`` reads both (and files written before float32 existed) into float64, and
the rows a supervised run streams while it goes (``<stem>.partial.f64``: a header of
``PARTIAL_HEADER`` bytes, magic, row count, row width and the writer's process id as
int64, then the raw float64 rows; the channel names in ``<stem>.partial.json``), also
those of a run whose process was killed.
"""

from __future__ import annotations

import csv
import json
import zipfile
from collections.abc import Collection, Iterable
from pathlib import Path
from typing import IO, Any, TypeAlias

import numpy as np
import numpy.typing as npt

from cosim.base.errors import CosimError
from cosim.base.fsio import atomic_write, check_output_dir
from cosim.results import staging
from emla_spec import registry
from emla_spec.registry import Interface

#: a recorded channel, or the rows x columns of a recording
FloatArray: TypeAlias = "npt.NDArray[np.float64]"

# short names used by metrics and plots -> qualified channel of the closed loop
ALIASES = {
    "x_ref": "trajectory.x_ref",
    "v_ref": "trajectory.v_ref",
    "a_ref": "trajectory.a_ref",
    "x": "plant.x",
    "v": "plant.v",
    "i_q": "plant.i_q",
    "i_d": "plant.i_d",
    "x_true": "plant.x_true",
    "v_true": "plant.v_true",
    "tau_m": "plant.tau_m",
    "omega_m": "plant.omega_m",
    "F_L": "plant.F_L",
    "u_q": "controller.u_q",
    "u_d": "controller.u_d",
    "tau_ref": "controller.tau_ref",
    "i_q_ref": "controller.i_q_ref",
    "e_1": "controller.e_1",
    "e_2": "controller.e_2",
    "e_3": "controller.e_3",
    "e_4": "controller.e_4",
    "theta_hat_1": "controller.theta_hat_1",
    "theta_hat_2": "controller.theta_hat_2",
    "theta_hat_3": "controller.theta_hat_3",
    "theta_hat_4": "controller.theta_hat_4",
    "constraint_events": "controller.constraint_events",
    "drive_u_q": "plant.drive_u_q",
    "drive_u_d": "plant.drive_u_d",
    "drive_i_q_ref": "plant.drive_i_q_ref",
    "drive_limited": "plant.drive_limited",
}


#: zlib level of the NPZ recordings: 0, stored, measured against 1, 2, 3, numpy's 6 and 9 on
#: the paper scenario's recordings (docs/benchmarks.md, "Recordings"): the float32 channels
#: carry sensor noise in their low bits, so level 1 takes only a third to two fifths off a
#: file for about 12 k instructions per recorded step, a sixth of a run's step
NPZ_COMPRESSION_LEVEL = 0

#: the zlib level of the ``"deflate"`` format token (``--deflate``): level 1, as small as
#: levels 2-9 within 2 % (docs/benchmarks.md, "Recordings")
DEFLATE_LEVEL = 1


def formats_of(
    *, full_precision: bool = False, deflate: bool = False, csv: bool = False
) -> tuple[str, ...]:
    """The format tokens of ``Recording.save`` for the command-line flags
    ``--full-precision`` (npz64, else npz), ``--deflate`` and ``--csv``."""
    return (
        ("npz64" if full_precision else "npz",)
        + (("deflate",) if deflate else ())
        + (("csv",) if csv else ())
    )


def check_npz_level(level: object) -> int:
    """``level`` if it is a zlib level (an int 0-9), else ``CosimError`` naming it."""
    if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level <= 9:
        raise CosimError(f"npz_level = {level!r}: not a zlib level (an integer 0-9; 0 stores)")
    return level


def write_npz(fh: IO[bytes], arrays: dict[str, Any], level: int | None = None) -> None:
    """``arrays`` as an NPZ file into the binary file ``fh``: the zip of ``<key>.npy``
    members numpy writes, stored at level 0 (as ``numpy.savez``), else deflated at that
    zlib level (``numpy.savez_compressed`` always takes zlib's 6); ``level`` None is
    ``NPZ_COMPRESSION_LEVEL``."""
    level = check_npz_level(NPZ_COMPRESSION_LEVEL if level is None else level)
    compression = zipfile.ZIP_STORED if level == 0 else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(
        fh, mode="w", compression=compression, compresslevel=level or None, allowZip64=True
    ) as zf:
        for key, value in arrays.items():
            with zf.open(key + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


#: the header of a streamed row file: magic, rows, row width, writer's pid (int64 each)
PARTIAL_MAGIC = b"EMLAROWS"
PARTIAL_HEADER = 32
PARTIAL_SUFFIX = ".partial.f64"


def partial_sidecar(path: Path) -> Path:
    """``<stem>.partial.json`` (the channel names) of ``<stem>.partial.f64``."""
    return Path(str(path)[: -len(".f64")] + ".json")


def partial_header(path: Path) -> tuple[int, int, int]:
    """(rows, row width, writer's pid) of a streamed row file; ``CosimError`` if it is
    not one."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(PARTIAL_HEADER)
    except OSError as exc:
        raise CosimError(f"recording {path} cannot be read: {exc.strerror or exc}") from None
    if len(head) < PARTIAL_HEADER or head[:8] != PARTIAL_MAGIC:
        raise CosimError(f"recording {path}: not a row file of emla-cosim (no header)")
    rows, width, pid = np.frombuffer(head[8:32], dtype="<i8")
    return int(rows), int(width), int(pid)


def _is_complete(npz: Path) -> bool:
    """True if ``npz`` is a readable recording of a run that was not aborted."""
    if not npz.is_file():
        return False
    try:
        with np.load(npz, allow_pickle=False) as z:
            return "aborted" not in json.loads(str(z["meta"]))
    except Exception:  # unreadable: nothing worth keeping
        return False


class Recording:
    def __init__(
        self, names: Iterable[str], data: npt.ArrayLike, meta: dict[str, Any] | None = None
    ) -> None:
        self.names = list(names)
        self.data: FloatArray = np.asarray(data, dtype=float).reshape(-1, len(self.names))
        self.meta: dict[str, Any] = dict(meta or {})
        self._index = {n: i for i, n in enumerate(self.names)}

    def __len__(self) -> int:
        return len(self.data)

    def __contains__(self, name: str) -> bool:
        if name in self._index or ALIASES.get(name) in self._index:
            return True
        # the load force: injected (plant.F_L) or the output of a load FMU (load.F_L)
        return name in ("F_L", "plant.F_L", "load.F_L") and "load.F_L" in self._index

    def __getitem__(self, name: str) -> FloatArray:
        i = self._index.get(name)
        if i is None:
            alias = ALIASES.get(name)
            if alias is None and name == "load.F_L":
                alias = "plant.F_L"
            i = self._index.get(alias) if alias else None
            if i is None and name == "F_L":
                i = self._index.get("load.F_L")
        if i is None:
            raise KeyError(f"no recorded channel {name!r} (have: {', '.join(self.names)})")
        return self.data[:, i]

    @property
    def interface(self) -> Interface:
        """The interface of the run: as its metadata names it, else the one the plant's
        recorded parameters were set up for (``emla_spec.registry.interface_of``)."""
        if "interface" in self.meta:
            return registry.interface(self.meta["interface"])
        plant = (self.meta.get("parameters") or {}).get("plant") or {}
        return registry.interface_of(plant)

    @property
    def aborted(self) -> str | None:
        return self.meta.get("aborted")

    # --- files ----------------------------------------------------------------
    @staticmethod
    def check_writable(stem: Path) -> None:
        check_output_dir(Path(stem).parent)

    def save(
        self, stem: Path, formats: Collection[str] = ("csv", "npz"), npz_level: int | None = None
    ) -> list[Path]:
        """Write ``stem.csv`` and/or ``stem.npz``; returns the paths written.  The NPZ is
        written at zlib level ``npz_level`` (0 stores, 1-9 deflate; None: ``DEFLATE_LEVEL`` if
        ``formats`` has ``"deflate"``, else ``NPZ_COMPRESSION_LEVEL``, 0).

        Each file is written to a temporary file beside it and renamed into place
        (``cosim.base.fsio.atomic_write``): a concurrent run or reader never sees a partial file.

        The rows of an aborted run never replace the complete recording of an earlier run
        (whose metrics, plots and page are beside it): they go to ``stem.aborted.npz``
        (``.csv``) then, and ``kept_whole`` names the recording kept; a whole run's
        recording removes such files of an earlier abort.  While a
        ``cosim.results.staging.Staging`` is active, a whole recording is written as
        ``stem.staged.<id>.npz`` (``.csv``), renamed when the set it belongs to is complete.
        """
        stem = Path(stem)
        self.check_writable(stem)
        tag = ""
        self.kept_whole: Path | None = None
        stage = staging.current()
        if stage is not None and not self.aborted:  # one of a set: renamed in place later
            tag = stage.tag
            stage.add(self, stem, _is_complete(stem.with_suffix(".npz")))
        elif self.aborted and _is_complete(stem.with_suffix(".npz")):
            tag, self.kept_whole = ".aborted", stem.with_suffix(".npz")
        elif not self.aborted:  # a whole run replaces the set, an earlier abort's rows too
            for old in (stem.with_suffix(".aborted.npz"), stem.with_suffix(".aborted.csv")):
                old.unlink(missing_ok=True)
        if npz_level is not None:
            check_npz_level(npz_level)
        unknown = set(formats) - {"csv", "npz", "npz64", "deflate"}
        if unknown:
            raise CosimError(
                f"unknown recording formats {sorted(unknown)} (csv, npz, npz64, deflate)"
            )
        if {"npz", "npz64"} <= set(formats):
            raise CosimError("formats: npz (float32) or npz64 (float64), not both")
        if "deflate" in formats and not {"npz", "npz64"} & set(formats):
            raise CosimError("formats: deflate is for an NPZ recording (with npz or npz64)")
        if npz_level is None and "deflate" in formats:
            npz_level = DEFLATE_LEVEL
        paths: list[Path] = []
        if "csv" in formats:
            csv_path = stem.with_suffix(tag + ".csv")
            with atomic_write(csv_path, "w", newline="") as fh:
                w = csv.writer(fh, quoting=csv.QUOTE_NONE, escapechar="\\")
                fh.write(",".join(f'"{n}"' for n in self.names) + "\n")
                for row in self.data:
                    w.writerow([repr(float(v)) for v in row])
            paths.append(csv_path)
        if "npz" in formats or "npz64" in formats:
            npz_path = stem.with_suffix(tag + ".npz")
            full = "npz64" in formats
            meta = {**self.meta, "npz_precision": "float64" if full else "float32"}
            arrays = {
                "data": self.data if full else self.data.astype(np.float32),
                "names": np.array(self.names),
                "meta": np.array(json.dumps(meta, default=str)),
            }
            if not full and "time" in self._index:
                arrays["time"] = self.data[:, self._index["time"]]
            with atomic_write(npz_path, "wb") as fh:
                write_npz(fh, arrays, npz_level)
            paths.append(npz_path)
        self.saved = paths
        return paths

    @classmethod
    def load(cls, path: Path) -> Recording:
        """A recording saved by ``save`` (.npz or .csv); a missing, unreadable or foreign
        file raises ``CosimError`` naming it."""
        path = Path(path)
        partial = path.name.endswith(PARTIAL_SUFFIX)
        if path.suffix not in (".npz", ".csv") and not partial:
            raise CosimError(
                f"{path}: expected a .csv or .npz recording (or the {PARTIAL_SUFFIX} rows of "
                "a run that did not end)"
            )
        if not path.is_file():
            raise CosimError(
                f"recording {path}: " + ("is a folder" if path.is_dir() else "no such file")
            )
        if partial:
            return cls._load_partial(path)
        try:
            if path.suffix == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    names = [str(n) for n in z["names"]]
                    data = np.asarray(z["data"], dtype=float)
                    if "time" in z.files:  # float32 data: the exact float64 time column
                        data[:, names.index("time")] = z["time"]
                    return cls(names, data, json.loads(str(z["meta"])))
            with open(path) as fh:
                header = fh.readline().strip()
            names = [h.strip().strip('"') for h in header.split(",")]
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            return cls(names, data, {})
        except CosimError:
            raise
        except Exception as exc:  # numpy/zipfile/json raise many kinds for a foreign file
            raise CosimError(
                f"recording {path} cannot be read: {type(exc).__name__}: {exc}"
            ) from None

    @classmethod
    def _load_partial(cls, path: Path) -> Recording:
        """The complete rows of a streamed row file (``<stem>.partial.f64``), as many as
        its header counts, the names from its ``.partial.json``."""
        rows, width, pid = partial_header(path)
        try:
            names = json.loads(partial_sidecar(path).read_text())["names"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CosimError(
                f"recording {path}: its channel names ({partial_sidecar(path)}) cannot be "
                f"read: {exc}"
            ) from None
        size = path.stat().st_size
        if len(names) != width or rows < 0 or PARTIAL_HEADER + rows * width * 8 > size:
            raise CosimError(
                f"recording {path}: its header (rows={rows}, row width={width}) does not "
                f"match its {len(names)} channel names and {size} bytes"
            )
        data = np.fromfile(path, dtype=np.float64, count=rows * width, offset=PARTIAL_HEADER)
        meta = {
            "aborted": f"the rows streamed by a run that did not end (process {pid}): {rows} rows",
            "partial": str(path),
        }
        return cls(names, data.reshape(rows, width), meta)
