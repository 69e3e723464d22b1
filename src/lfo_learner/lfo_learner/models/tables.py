"""Sorted context-key tables: the one lookup the tabular models share.

Why sorted keys: BNk's count tables and the DBN's CPTs keep a row only for the contexts the training traces
contain (a mixed-radix int64 key per context), so a table is a sorted key array plus its rows, and looking a
context up is a binary search (:func:`numpy.searchsorted`) instead of a dense array of every possible context.
"""

from __future__ import annotations

import numpy as np


def lookup(keys: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(found mask, row index) of ``query`` keys in the sorted array ``keys``; the index is valid where found."""
    query = np.asarray(query)
    if not len(keys):
        return np.zeros(np.shape(query), dtype=bool), np.zeros(np.shape(query), dtype=np.int64)
    j = np.searchsorted(keys, query)
    jj = np.minimum(j, len(keys) - 1)
    return (j < len(keys)) & (keys[jj] == query), jj
