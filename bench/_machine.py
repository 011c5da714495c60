"""The machine facts every benchmark record carries.

The project's CPU host is a shared virtual machine whose speed varies from minute to minute, and
``platform.processor()`` is empty on it. Each record therefore names the CPU as ``/proc/cpuinfo``
gives it, with its family and model numbers (a KVM guest shows only "AMD EPYC"), and the load
average when the record was written. Neither tells the host's speed at the time;
``_reference.py``'s timing reference does.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

CPUINFO = Path("/proc/cpuinfo")


def cpu_identity(cpuinfo: Path = CPUINFO) -> dict:
    """The first CPU's model name, family, model and AVX-512 support.

    Parameters
    ----------
    cpuinfo : Path
        A Linux ``/proc/cpuinfo``; where it is missing (macOS), only ``platform.processor()``.

    Returns
    -------
    dict
        ``model_name`` (str), ``family_model`` (str, "family/model", or None) and ``avx512f``
        (bool, or None where unknown).
    """
    if not cpuinfo.is_file():
        return {"model_name": platform.processor(), "family_model": None, "avx512f": None}
    fields: dict[str, str] = {}
    for line in cpuinfo.read_text().splitlines():
        if not line.strip():
            break  # the first processor's block ends at the first blank line
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    family, model = fields.get("cpu family"), fields.get("model")
    return {"model_name": fields.get("model name", platform.processor()),
            "family_model": f"{family}/{model}" if family and model else None,
            "avx512f": "avx512f" in fields.get("flags", "").split()}


def machine(**extra) -> dict:
    """The record's ``machine`` entry: the CPU, the software versions and the load average.

    Parameters
    ----------
    **extra
        Benchmark-specific facts (pinned core, thread settings), added as they are.
    """
    info = {"cpu": cpu_identity(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "load_avg_1_5_15": [round(x, 2) for x in os.getloadavg()]}
    if "torch" in sys.modules:
        info["torch"] = sys.modules["torch"].__version__
    return {**info, **extra}


def record_head(name: str, argv: list[str] | None) -> dict:
    """The first entries of a record: its name, the UTC time, the command and the load average.

    ``argv`` is the script's arguments (``None``: ``sys.argv[1:]``).
    """
    return {"name": name,
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "command": f"python bench/{name}.py " + " ".join(argv or sys.argv[1:]),
            "load_avg_1_5_15": [round(x, 2) for x in os.getloadavg()]}


def write_record(path: Path, record: dict) -> None:
    """Print the record's markdown and write it as JSON to ``path`` (folders made)."""
    print(record["markdown"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
