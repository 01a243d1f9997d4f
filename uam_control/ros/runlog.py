"""The plant's run log (.npz): one array per SimResult field plus extras, meta as JSON."""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np


def save_run_log(path, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write a run log: one array per SimResult field (plus extras), ``meta`` as JSON."""
    import json
    import os
    from pathlib import Path
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + '.part')
    with open(tmp, 'wb') as f:
        np.savez(f, meta=np.array(json.dumps(dict(meta), default=float)), **arrays)
    os.replace(tmp, p)  # a reader never sees half a file


def load_run_log(path):
    """Read a run log written by the plant node: (SimResult, extras dict, meta dict).

    ``t`` is rebuilt as ``k dt``; extras are the arrays that are not SimResult fields
    (cmd_tick, cmd_latency, wall, w_hat, tau_controller).
    """
    import json

    from uam_control.result import SimResult
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z['meta']))
        arrays = {k: z[k] for k in z.files if k != 'meta'}
    n = arrays['q'].shape[0]
    arrays['t'] = np.arange(n) * float(meta['dt'])
    fields = {k: arrays[k] for k in SimResult.ARRAY_FIELDS}
    fields.update({k: arrays[k] for k in SimResult.MEASURED_FIELDS if k in arrays})
    known = set(SimResult.ARRAY_FIELDS) | set(SimResult.MEASURED_FIELDS)
    extras = {k: v for k, v in arrays.items() if k not in known}
    slim = {k: v for k, v in meta.items() if k != 'config'}
    result = SimResult(case=meta['case'], controller=meta['controller'], meta=slim, **fields)
    return result, extras, meta
