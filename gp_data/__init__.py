"""gp_data: GarmentCode garments -> garment-particle datasets.

The Python API mirrors the ``gpdata`` commands one to one (same names, same arguments as the
options, ``progress`` for ``--quiet``)::

    import gp_data
    s = gp_data.build("tests/data", "out/sample")            # gpdata build tests/data out/sample
    gp_data.validate("out/sample", sample=0)                  # gpdata validate out/sample --sample 0
    t = gp_data.read("out/sample", garment="rand_0NZAEEONY5")  # one garment's particle rows (pyarrow)
    ds = gp_data.GarmentDataset("out/sample", split="train")  # PyTorch dataset (needs the train extra)
    gp_data.fit("out/sample", "configs/tiny.json", "runs/tiny")  # gpdata train (gp_data.train is the subpackage)

Names are imported on first use, so ``import gp_data`` stays light (no torch, no matplotlib).
"""
from __future__ import annotations

import importlib

from gp_data.config import BuildConfig
from gp_data.errors import ConfigError, GarmentError, GPDataError

__version__ = "0.1.0"

# name -> (module, attribute); the CLI command each mirrors is in the comment
_API = {
    "inspect": ("gp_data.stages.ingest", "inspect_garment"),  # gpdata inspect FOLDER
    "particles": ("gp_data.stages.particles", "process_garment"),  # gpdata particles FOLDER (in memory)
    "write_particles": ("gp_data.stages.particles", "write_garment"),  # gpdata particles FOLDER OUT_DIR
    "build": ("gp_data.dataset.build", "build_dataset"),  # gpdata build RAW_DIR OUT_DIR
    "filter": ("gp_data.dataset.filter", "filter_dataset"),  # gpdata filter DATASET OUT
    "read": ("gp_data.dataset.reader", "read_table"),  # particle rows of any source (all or one garment)
    "read_info": ("gp_data.dataset.reader", "read_info"),  # dataset.json
    "read_garments": ("gp_data.dataset.reader", "read_garments"),  # garments.parquet
    "validate": ("gp_data.analysis.validate", "validate_dataset"),  # gpdata validate DATASET
    "show": ("gp_data.analysis.show", "show"),  # gpdata show SOURCE --png OUT.png
    "recover": ("gp_data.pattern.recover", "recover_from_table"),  # gpdata recover PARTICLES
    "export": ("gp_data.pattern.table", "export_garment"),  # gpdata export DATASET GARMENT OUT
    "patterns_from_particles": ("gp_data.train.ppf_sample", "patterns_from_particles"),  # gpdata pattern RUN ...
    "fit": ("gp_data.train.train", "train"),  # gpdata train DATASET --config FILE
    "sample": ("gp_data.train.sample", "sample"),  # gpdata sample RUN OUT
    "edit": ("gp_data.train.edit", "edit_from_files"),  # gpdata edit RUN OUT
    "evaluate": ("gp_data.train.evaluate", "evaluate_sets"),  # gpdata eval GENERATED REFERENCE
    "GarmentDataset": ("gp_data.train.data", "GarmentDataset"),  # torch Dataset of a built data set
    "TrainConfig": ("gp_data.train.config", "TrainConfig"),
}

# gpdata command -> its API name (``eval`` is a Python builtin; ``gp_data.train`` and ``gp_data.pattern``
# are subpackages, so ``gpdata train`` is ``gp_data.fit`` and ``gpdata pattern`` ``patterns_from_particles``)
COMMANDS = {"inspect": "inspect", "particles": "write_particles", "build": "build", "filter": "filter",
            "validate": "validate", "show": "show", "recover": "recover", "train": "fit", "sample": "sample",
            "edit": "edit", "eval": "evaluate", "export": "export",
            "pattern": "patterns_from_particles"}

__all__ = [
    "BuildConfig",
    "ConfigError",
    "GPDataError",
    "GarmentDataset",
    "GarmentError",
    "TrainConfig",
    "__version__",
    "build",
    "edit",
    "evaluate",
    "export",
    "filter",
    "fit",
    "inspect",
    "particles",
    "patterns_from_particles",
    "read",
    "read_garments",
    "read_info",
    "recover",
    "sample",
    "show",
    "validate",
    "write_particles",
]


def __getattr__(name: str):
    try:
        module, attr = _API[name]
    except KeyError:
        raise AttributeError(f"module 'gp_data' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
