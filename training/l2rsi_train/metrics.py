"""Loss and retrieval metrics."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def symmetric_info_nce(fq: torch.Tensor, fp: torch.Tensor, tau: float = 0.1) -> torch.Tensor:
    """Symmetric InfoNCE over in-batch negatives (paper eq. 1, Sample4Geo): row i of `fq` pairs with
    row i of `fp`. Returns the mean over the batch of (L_q->p + L_p->q) / 2 (the paper writes the
    sum; halving only rescales the gradient, which Adam ignores)."""
    logits = fq @ fp.t() / tau
    target = torch.arange(fq.shape[0], device=fq.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.t(), target))


def recall_at_n(q_desc: np.ndarray, m_desc: np.ndarray, truths: np.ndarray, centres: np.ndarray,
                ns=(1, 5, 10), radius: float = 30.0, chunk: int = 1024) -> dict:
    """SPEC §6 Recall@N: a query counts if any of its top-N map submaps (by dot product) has its centre
    within `radius` of the query's truth. Denominator: all queries. Also returns `no_positive`, the
    number of queries with no map submap within `radius` at all (they can never count)."""
    q_desc = np.asarray(q_desc, np.float32)
    m_desc = np.asarray(m_desc, np.float32)
    nq = len(q_desc)
    out = {f"r@{n}": 0.0 for n in ns}
    out["queries"] = nq
    if nq == 0 or len(m_desc) == 0:
        out["no_positive"] = nq
        return out
    nmax = min(max(ns), len(m_desc))
    hits = {n: 0 for n in ns}
    no_pos = 0
    for s in range(0, nq, chunk):
        sims = q_desc[s:s + chunk] @ m_desc.T
        top = np.argpartition(-sims, nmax - 1, axis=1)[:, :nmax] if nmax < sims.shape[1] else np.tile(np.arange(sims.shape[1]), (len(sims), 1))
        order = np.take_along_axis(sims, top, 1).argsort(axis=1, kind="stable")[:, ::-1]
        top = np.take_along_axis(top, order, 1)
        t = truths[s:s + chunk]
        ok = np.hypot(centres[top, 0] - t[:, None, 0], centres[top, 1] - t[:, None, 1]) <= radius
        for n in ns:
            hits[n] += int(ok[:, :n].any(axis=1).sum())
        for ti in t:
            if not (np.hypot(centres[:, 0] - ti[0], centres[:, 1] - ti[1]) <= radius).any():
                no_pos += 1
    for n in ns:
        out[f"r@{n}"] = hits[n] / nq
    out["no_positive"] = no_pos
    return out
