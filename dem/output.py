"""Run outputs: the mass-time record (CSV), the run summary (JSON) and particle snapshots for ParaView.

Files are written whole or not at all (`dem.atomic`: a temporary file in the same folder, then `os.replace`),
so a run killed mid-write or a full disk never leaves a truncated CSV, JSON or VTK file behind; a failed write
is a `dem.atomic.WriteError` naming the file and the cause.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import meshio
import numpy as np

from dem import atomic

MASS_TIME_COLUMNS = ("time_s", "mass_in_silo_kg", "discharged_kg")


def ensure_writable_dir(path: str | Path) -> Path:
    """Create the output folder `path` (with its parents) unless it exists, and check that a file can be
    written in it by creating and removing a probe file: the one test that also catches read-only file
    systems, ACLs and quotas, where permission bits (os.access) can say yes. Raises OSError (its errno's
    subclass: PermissionError, NotADirectoryError, ...) whose filename is `path`; returns `path`.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        write_probe(path)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    return path


def write_probe(folder: str | Path) -> None:
    """Create and remove a probe file in the existing ``folder``; raises the OSError that writing there gives."""
    fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-probe-")
    os.close(fd)
    os.unlink(probe)


def write_mass_time_csv(path: str | Path, times_s, mass_in_silo_kg, discharged_kg) -> Path:
    """Write the discharge record as CSV: a header `time_s,mass_in_silo_kg,discharged_kg`, then one row
    per record. Times are seconds since the outlet opened; masses in kg. The three sequences must have
    equal length.
    """
    columns = [np.asarray(c, dtype=np.float64).ravel() for c in (times_s, mass_in_silo_kg, discharged_kg)]
    lengths = {len(c) for c in columns}
    if len(lengths) != 1:
        raise ValueError(f"mass-time columns differ in length: {[len(c) for c in columns]}")
    rows = [",".join(repr(float(v)) for v in row) for row in zip(*columns)]
    return _write_text(Path(path), "\n".join([",".join(MASS_TIME_COLUMNS), *rows]) + "\n")


def write_summary_json(path: str | Path, summary: Mapping[str, Any]) -> Path:
    """Write `summary` as indented JSON, atomically.

    Numpy scalars and arrays become numbers and lists, tuples lists, paths strings, dataclasses dicts;
    non-finite floats (NaN, inf) become null, so a failed run never shows a made-up number.
    """
    text = json.dumps(_jsonable(summary), indent=2, allow_nan=False)
    return _write_text(Path(path), text + "\n")


def _jsonable(obj: Any) -> Any:
    """`obj` converted to plain JSON types (see `write_summary_json`)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    raise TypeError(f"cannot write a {type(obj).__name__} to JSON: {obj!r}")


def _write_text(path: Path, text: str) -> Path:
    """Write `text` to `path` whole or not at all (`dem.atomic`), making its folder first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic.write_text(path, text)


class VtkSeriesWriter:
    """Particle snapshots as VTK XML unstructured grids plus a ParaView collection that orders them in time.

    Each `write` makes `particles_{step:09d}.vtu` (one vertex cell per particle; point data `velocity`,
    `radius`, `diameter`, `id`); `close` writes `particles.pvd` listing every frame with its time. Open the
    .pvd in ParaView and render the points with the Point Gaussian representation, scale array `radius`.
    Use as a context manager to have `close` called at the end. `frames`: the (time_s, file name) of frames an
    earlier session of the same run wrote there (a resumed run, see `frames`), listed first.
    """

    PVD_NAME = "particles.pvd"

    def __init__(self, out_dir: str | Path, frames: list[tuple[float, str]] = ()) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._frames: list[tuple[float, str]] = list(frames)

    @property
    def frames(self) -> list[tuple[float, str]]:
        """The (time_s, file name) of every frame so far, in order (a copy: what a checkpoint saves)."""
        return list(self._frames)

    def write(self, step: int, time_s: float, positions_m, velocities_m_s, radius_m, ids) -> Path | None:
        """Write one frame and return its path; an empty system (no particles left) writes nothing."""
        positions = _array(positions_m, np.float64, (-1, 3), "positions_m")
        n = len(positions)
        velocities = _array(velocities_m_s, np.float64, (n, 3), "velocities_m_s")
        radius = _array(radius_m, np.float64, (n,), "radius_m")
        ident = _array(ids, np.int64, (n,), "ids")
        if n == 0:
            return None
        mesh = meshio.Mesh(
            points=positions,
            cells=[("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))],
            point_data={"velocity": velocities, "radius": radius, "diameter": 2.0 * radius, "id": ident},
        )
        name = f"particles_{int(step):09d}.vtu"
        with atomic.atomic_path(self.out_dir / name) as tmp:
            meshio.write(tmp, mesh, file_format="vtu")
        self._frames.append((float(time_s), name))
        return self.out_dir / name

    def close(self) -> Path:
        """Write the `particles.pvd` collection of the frames written so far; return its path."""
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        collection = ET.SubElement(root, "Collection")
        for time_s, name in self._frames:
            ET.SubElement(collection, "DataSet", timestep=repr(time_s), group="", part="0", file=name)
        ET.indent(root)
        text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
        return _write_text(self.out_dir / self.PVD_NAME, text)

    def __enter__(self) -> VtkSeriesWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _array(values, dtype, shape: tuple[int, ...], name: str) -> np.ndarray:
    """`values` as a contiguous array of `dtype`; ValueError naming `name` unless its shape matches
    `shape` (-1: any length)."""
    arr = np.ascontiguousarray(values, dtype=dtype)
    if arr.ndim != len(shape) or any(want not in (-1, got) for want, got in zip(shape, arr.shape)):
        raise ValueError(f"{name} must have shape {shape} (-1: any length), got {arr.shape}")
    return arr
