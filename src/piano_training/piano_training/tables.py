"""The learned tables of a run in one file: four Q tables, the training agent's tables, metadata.

A NumPy .npz with arrays q0..q3, the training agent's arrays as training_<name> (v for the paper's
agent), the intermediate agent's as intermediate_<name> (only agents that learn something have
any: mode `heading`), plus `meta`, a JSON string with the format name and version, the scenario
and the parameters.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "piano-tables"
VERSION = 1


class TablesError(ValueError):
    """A tables file that cannot be used; str() is one line naming the file."""


def save_tables(path: str | Path, q_tables: list[np.ndarray], training: dict[str, np.ndarray],
                meta: dict[str, Any], intermediate: dict[str, np.ndarray] | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": FORMAT, "version": VERSION, **meta}
    arrays = {f"q{i}": q for i, q in enumerate(q_tables)}
    arrays.update({f"training_{k}": v for k, v in training.items()})
    arrays.update({f"intermediate_{k}": v for k, v in (intermediate or {}).items()})
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, meta=np.array(json.dumps(header)), **arrays)
    tmp.replace(path)  # never leave a half-written tables file behind
    return path


def load_tables(path: str | Path) -> tuple[list[np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    path = Path(path)
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise TablesError(f"{path}: not an .npz tables file (a single array)")
        with loaded as data:
            files = set(data.files)
            if "meta" not in files:
                raise TablesError(f"{path}: not a piano tables file (no 'meta' entry)")
            meta = json.loads(str(data["meta"]))
            if not isinstance(meta, dict):
                raise TablesError(f"{path}: 'meta' is not a JSON object")
            if meta.get("format") != FORMAT:
                raise TablesError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
            if meta.get("version") != VERSION:
                raise TablesError(f"{path}: format version {meta.get('version')!r}, this program reads "
                                  f"version {VERSION}")
            missing = [f"q{i}" for i in range(4) if f"q{i}" not in files]
            if missing:
                raise TablesError(f"{path}: missing Q table(s) {', '.join(missing)}")
            q_tables = [np.array(data[f"q{i}"], dtype=np.float64) for i in range(4)]
            training = {k[len("training_"):]: np.array(data[k]) for k in files if k.startswith("training_")}
    except FileNotFoundError:
        raise TablesError(f"{path}: file not found") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, json.JSONDecodeError) as exc:
        if isinstance(exc, TablesError):
            raise
        raise TablesError(f"{path}: not a readable tables file ({exc})") from None
    return q_tables, training, meta


def load_intermediate_tables(path: str | Path) -> dict[str, np.ndarray]:
    """The intermediate agent's tables in a tables file (empty when it saved none); call after
    load_tables has accepted the file."""
    prefix = "intermediate_"
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k[len(prefix):]: np.array(data[k]) for k in data.files if k.startswith(prefix)}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise TablesError(f"{path}: not a readable tables file ({exc})") from None


def load_into(path: str | Path, learners, training, intermediate, parts: str = "all") -> dict[str, Any]:
    """Start a run's agents from a saved tables file: the corners' learners always, the training and the
    intermediate agent (anything with load_tables) when parts = 'all'. Returns the file's meta;
    TablesError names the file and what does not fit."""
    q_tables, training_tables, meta = load_tables(path)
    for learner, q in zip(learners, q_tables, strict=True):
        try:
            learner.load_table(q)
        except ValueError as exc:
            raise TablesError(f"{path}: {exc}") from None
    if parts == "all":
        try:
            training.load_tables(training_tables)
        except ValueError as exc:
            raise TablesError(f"{path}: {exc} (learned in {meta.get('scenario')!r}; "
                              "use --init-parts corners to load only the corners)") from None
        tables = load_intermediate_tables(path)
        if tables:  # a file from a run whose intermediate agent learned nothing leaves it empty
            try:
                intermediate.load_tables(tables)
            except ValueError as exc:
                raise TablesError(f"{path}: {exc}") from None
    return meta
