"""The one progress bar of gp_data: tqdm on stderr, shown only for work that lasts.

Every long-running library function takes ``progress: bool`` and wraps its loop in
:func:`bar`; the CLI's ``--quiet`` passes ``progress=False``. A bar appears only after
:data:`DELAY_S` seconds, so sub-second steps (reading three sample files, a handful of Chamfer
pairs) print nothing while real work still shows its rate and ETA.
"""
from __future__ import annotations

from tqdm import tqdm

DELAY_S = 1.0


def bar(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it", enabled: bool = True,
        initial: int = 0):
    """A tqdm bar (``with bar(...) as b: b.update()``, or iterate over it).

    Parameters
    ----------
    iterable : what to iterate over, or None for a manual bar (``total`` and ``update``)
    total : number of steps (default ``len(iterable)`` when it has one)
    desc, unit : label and unit name
    enabled : False disables it entirely (``--quiet``)
    initial : steps already done (a resumed job)
    """
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not enabled, initial=initial,
                dynamic_ncols=True, delay=DELAY_S)
