"""State-space models as files (.npz or .json)."""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np

from .. import io
from ..errors import DomainError
from ._trim import OperatingPoint


def save_statespace(sys: control.StateSpace, path: Path, op: OperatingPoint | None = None,
                    force: bool = False) -> Path:
    """Write a linear model to ``.npz`` (arrays A, B, C, D and names) or ``.json``.

    Parameters
    ----------
    sys : control.StateSpace
        The model, with state, input and output labels.
    path : Path
        Output file; its suffix (``.npz`` or ``.json``) picks the format.
    op : OperatingPoint, optional
        Stored with the model (the deviations are about it).
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
        The file written (atomically).

    Raises
    ------
    DomainError
        For another suffix.
    """
    path = Path(path)
    names = {"states": list(sys.state_labels), "inputs": list(sys.input_labels),
             "outputs": list(sys.output_labels)}
    if path.suffix == ".npz":
        def write(p):
            with open(p, "wb") as fh:
                np.savez(fh, A=sys.A, B=sys.B, C=sys.C, D=sys.D,
                         **{k: np.array(v) for k, v in names.items()},
                         operating_point=json.dumps(op.to_dict() if op else {}))
    elif path.suffix == ".json":
        doc = {"A": sys.A.tolist(), "B": sys.B.tolist(), "C": sys.C.tolist(),
               "D": sys.D.tolist(), **names,
               "operating_point": op.to_dict() if op else None,
               "note": "deviations from the operating point; SI units, radians"}

        def write(p):
            p.write_text(json.dumps(doc, indent=1))
    else:
        raise DomainError(f"{path}: a state-space file name must end in .npz or .json, "
                          f"not {path.suffix or 'nothing'!r}")
    return io.atomic_write(path, write, force)
