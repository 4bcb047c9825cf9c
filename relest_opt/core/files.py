"""Measurement files parsed to arrays: CSV, and 2-D pose graphs in g2o and TORO formats.

- **CSV**: a header naming the columns ``i,j,value`` and optionally ``weight``; each row says
  node ``i`` measured ``x_j - x_i`` as ``value`` (weight: inverse variance, default 1). Labels
  may be any text (all-integer labels become integers); an edge may be measured in one
  direction, both, or several times.
- **g2o** (``VERTEX_SE2 id x y theta``, ``EDGE_SE2 i j dx dy dtheta`` + the upper triangle of
  the 3 x 3 information matrix) and **TORO** (``VERTEX2``, ``EDGE2 i j dx dy dtheta`` +
  ``I_xx I_xy I_yy I_tt I_xt I_yt``): the pose graph's translations become relative
  measurements of one coordinate (``coordinate="x"`` or ``"y"``). An edge's translation is
  expressed in the frame of its first pose; ``frame="world"`` (default) rotates it into the
  world frame by that pose's heading as the file's ``VERTEX`` line gives it (the file's own
  estimate: the orientation is taken as known, the first stage of two-stage pose-graph
  initialisation), ``frame="local"`` uses it unrotated. The weight is the inverse of the
  chosen world coordinate's variance, from the edge's 2 x 2 translation information.
  Other lines (``FIX``, ``EQUIV``, landmarks, 3-D types) are skipped and counted in
  ``problem.origin["skipped"]``.

Every refusal names the file and line. Parsing is a pass over the lines (I/O bound) into
:class:`Measurements` (arrays and labels); ``Problem.read`` builds the problem from them
(``Problem.from_arrays``), so this module sits below the problem and imports nothing of it.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from relest_opt.core.errors import InvalidProblem

CSV_COLUMNS = ("i", "j", "value")
POSE_VERTICES = {"VERTEX_SE2": "g2o", "VERTEX2": "toro"}
POSE_EDGES = {"EDGE_SE2": "g2o", "EDGE2": "toro"}
FORMATS = ("csv", "g2o", "toro")


@dataclass(frozen=True)
class Measurements:
    """What a measurement file holds, as ``Problem.from_arrays`` takes it: measurement ``k``
    says node ``src[k]`` measured ``x_dst[k] - x_src[k]`` as ``values[k]``, with weight
    ``weights[k]`` (None: all 1); ``nodes`` are the indices' labels and ``origin`` says where
    the data came from."""

    src: np.ndarray
    dst: np.ndarray
    values: np.ndarray
    weights: np.ndarray | None
    nodes: list[Any]
    origin: dict[str, Any]


def parse(
    path: str | Path, *, format: str | None = None, coordinate: str = "x", frame: str = "world"
) -> Measurements:
    """The measurements in a file (module docstring); ``format`` is guessed from the suffix
    (``.csv``, ``.g2o``, ``.graph``/``.toro``) or the first line when not given."""
    path = Path(path)
    if not path.is_file():
        raise InvalidProblem(f"no measurement file at {path}")
    if coordinate not in ("x", "y"):
        raise InvalidProblem(f"coordinate must be 'x' or 'y', got {coordinate!r}")
    if frame not in ("world", "local"):
        raise InvalidProblem(f"frame must be 'world' or 'local', got {frame!r}")
    kind = format or _guess(path)
    if kind not in FORMATS:
        raise InvalidProblem(f"format must be one of {', '.join(FORMATS)}, got {kind!r}")
    if kind == "csv":
        return _read_csv(path)
    return _read_pose_graph(path, coordinate, frame)


def _guess(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".csv", ".g2o", ".toro"):
        return suffix[1:]
    if suffix == ".graph":
        return "toro"
    for _, tokens in _lines(path):
        if tokens[0] in POSE_VERTICES or tokens[0] in POSE_EDGES:
            return POSE_EDGES.get(tokens[0]) or POSE_VERTICES[tokens[0]]
        return "csv"
    raise InvalidProblem(f"{path} is empty: no measurements")


# ---------------------------------------------------------------------- CSV
def _read_csv(path: Path) -> Measurements:
    with path.open(newline="") as handle:
        rows = csv.reader(handle)
        header = next(rows, None)
        if header is None:
            raise InvalidProblem(f"{path} is empty: write a header i,j,value[,weight]")
        columns = [name.strip() for name in header]
        missing = [name for name in CSV_COLUMNS if name not in columns]
        if missing:
            raise InvalidProblem(
                f"{path}, line 1: the header {','.join(columns)!r} lacks column(s) "
                f"{', '.join(missing)}; write i,j,value[,weight]"
            )
        at = {name: columns.index(name) for name in (*CSV_COLUMNS, "weight") if name in columns}
        src, dst, values, weights = [], [], [], []
        for line, row in enumerate(rows, start=2):
            if not row or not any(cell.strip() for cell in row):
                continue
            if len(row) != len(columns):
                raise InvalidProblem(
                    f"{path}, line {line}: {len(row)} fields, the header has {len(columns)}"
                )
            src.append(row[at["i"]].strip())
            dst.append(row[at["j"]].strip())
            values.append(_number(path, line, "value", row[at["value"]]))
            if "weight" in at:
                weight = _number(path, line, "weight", row[at["weight"]])
                if weight <= 0:
                    raise InvalidProblem(
                        f"{path}, line {line}: weight {weight} must be > 0 (an inverse variance)"
                    )
                weights.append(weight)
            if src[-1] == dst[-1]:
                raise InvalidProblem(
                    f"{path}, line {line}: node {src[-1]!r} measured against itself"
                )
    if not src:
        raise InvalidProblem(f"{path} has a header but no measurements")
    labels, index = _labels(src + dst)
    origin = {"source": "file", "file": str(path), "format": "csv"}
    return Measurements(
        index[: len(src)],
        index[len(src) :],
        np.array(values),
        np.array(weights) if weights else None,
        nodes=labels,
        origin=origin,
    )


def _labels(raw: list[str]) -> tuple[list[Any], np.ndarray]:
    """Sorted distinct labels (integers when every label is one) and each entry's index."""
    try:
        numbers = np.array([int(label) for label in raw], dtype=np.int64)
    except ValueError:
        labels, inverse = np.unique(np.array(raw, dtype=object).astype(str), return_inverse=True)
        return labels.tolist(), inverse
    labels, inverse = np.unique(numbers, return_inverse=True)
    return labels.tolist(), inverse


def _number(path: Path, line: int, what: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InvalidProblem(
            f"{path}, line {line}: {what} {text.strip()!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise InvalidProblem(f"{path}, line {line}: {what} {text.strip()} is not finite")
    return value


# ---------------------------------------------------------------------- pose graphs
def _read_pose_graph(path: Path, coordinate: str, frame: str) -> Measurements:
    headings: dict[int, float] = {}
    edges: list[tuple[int, int, int, float, float, np.ndarray]] = []  # line, i, j, dx, dy, info
    skipped: Counter[str] = Counter()
    for line, tokens in _lines(path):
        tag = tokens[0]
        if tag in POSE_VERTICES:
            numbers = _numbers(path, line, tokens, 4)
            headings[int(numbers[0])] = numbers[3]
        elif tag in POSE_EDGES:
            numbers = _numbers(path, line, tokens, 11)
            i, j = int(numbers[0]), int(numbers[1])
            if i == j:
                raise InvalidProblem(f"{path}, line {line}: edge from pose {i} to itself")
            edges.append(
                (line, i, j, numbers[2], numbers[3], _translation_information(tag, numbers[5:]))
            )
        else:
            skipped[tag] += 1
    if not edges:
        raise InvalidProblem(f"{path} has no EDGE_SE2 or EDGE2 lines: no measurements")
    lines = np.array([e[0] for e in edges])
    first = np.array([e[1] for e in edges])
    second = np.array([e[2] for e in edges])
    local = np.array([[e[3], e[4]] for e in edges])
    information = np.array([e[5] for e in edges])
    if frame == "world":
        unknown = [k for k, pose in enumerate(first) if int(pose) not in headings]
        if unknown:
            k = unknown[0]
            raise InvalidProblem(
                f"{path}, line {lines[k]}: pose {first[k]} has no VERTEX line, so its heading "
                "(needed to rotate the translation into the world frame) is unknown; add it, "
                "or read with frame='local'"
            )
        theta = np.array([headings[int(pose)] for pose in first])
    else:
        theta = np.zeros(first.size)
    cos, sin = np.cos(theta), np.sin(theta)
    rotation = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)
    world = np.einsum("kab,kb->ka", rotation, local)
    covariance = rotation @ _inverse(path, lines, information) @ rotation.transpose(0, 2, 1)
    c = 0 if coordinate == "x" else 1
    labels, index = np.unique(np.concatenate([first, second]), return_inverse=True)
    origin = {
        "source": "file",
        "file": str(path),
        "format": _format_of(path),
        "coordinate": coordinate,
        "frame": frame,
        "skipped": dict(skipped),
    }
    return Measurements(
        index[: first.size],
        index[first.size :],
        world[:, c],
        1.0 / covariance[:, c, c],
        nodes=labels.tolist(),
        origin=origin,
    )


def _translation_information(tag: str, upper: list[float]) -> list[list[float]]:
    """The 2 x 2 information of the translation, from the file's entries."""
    if tag == "EDGE_SE2":  # g2o: I11 I12 I13 I22 I23 I33
        xx, xy, yy = upper[0], upper[1], upper[3]
    else:  # TORO: I_xx I_xy I_yy I_tt I_xt I_yt
        xx, xy, yy = upper[0], upper[1], upper[2]
    return [[xx, xy], [xy, yy]]


def _inverse(path: Path, lines: np.ndarray, information: np.ndarray) -> np.ndarray:
    det = information[:, 0, 0] * information[:, 1, 1] - information[:, 0, 1] ** 2
    bad = np.flatnonzero(~(det > 0) | ~(information[:, 0, 0] > 0))
    if bad.size:
        raise InvalidProblem(
            f"{path}, line {lines[bad[0]]}: the translation's information matrix is not "
            "positive definite"
        )
    inverse = np.empty_like(information)
    inverse[:, 0, 0] = information[:, 1, 1] / det
    inverse[:, 1, 1] = information[:, 0, 0] / det
    inverse[:, 0, 1] = inverse[:, 1, 0] = -information[:, 0, 1] / det
    return inverse


def _format_of(path: Path) -> str:
    for _, tokens in _lines(path):
        if tokens[0] in POSE_EDGES:
            return POSE_EDGES[tokens[0]]
    return "g2o"


def _numbers(path: Path, line: int, tokens: list[str], count: int) -> list[float]:
    if len(tokens) < count + 1:
        raise InvalidProblem(
            f"{path}, line {line}: {tokens[0]} needs {count} numbers, has {len(tokens) - 1}"
        )
    return [_number(path, line, tokens[0], text) for text in tokens[1 : count + 1]]


def _lines(path: Path) -> Iterator[tuple[int, list[str]]]:
    with path.open() as handle:
        for line, text in enumerate(handle, start=1):
            tokens = text.split()
            if tokens and not tokens[0].startswith("#"):
                yield line, tokens
