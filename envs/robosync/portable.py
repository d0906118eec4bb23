"""Platform-stable arithmetic: the same bits on every CPU, so a committed record reproduces anywhere.

NumPy's own ``np.exp``/``np.log`` take SIMD paths on CPUs with AVX-512 whose last bits differ from
other CPUs', and those bits grow into different episodes (a gain set, a score). Every transcendental
function whose result enters a controller's gains, a training reward or a score goes through the C
library (Python's ``math``), one element at a time: :func:`exp`, :func:`log`, :func:`log10`, or
:func:`elementwise` for any other ``math`` function. The controllers, the tuner space, the
gains envs and the scoring all call these.

The versions that key stored results are digests of canonical JSON (:func:`json_digest`: keys
sorted) or of a text (:func:`text_digest`), the same on every machine.

>>> import math
>>> exp([0.0, 1.0]).tolist() == [1.0, math.e]
True
>>> log(np.array([[1.0]])).shape
(1, 1)
>>> json_digest({"b": 1, "a": 2}) == json_digest({"a": 2, "b": 1})
True
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np


def elementwise(f, x) -> np.ndarray:
    """``f`` (a ``math`` function of one float) of each element of ``x``, as a float64 array of ``x``'s shape."""
    x = np.asarray(x, dtype=float)
    return np.array([f(v) for v in x.ravel().tolist()], dtype=float).reshape(x.shape)


def exp(x) -> np.ndarray:
    """``exp`` of each element by the C library (module docstring)."""
    return elementwise(math.exp, x)


def log(x) -> np.ndarray:
    """The natural ``log`` of each element by the C library (module docstring)."""
    return elementwise(math.log, x)


def log10(x) -> np.ndarray:
    """``log10`` of each element by the C library (module docstring)."""
    return elementwise(math.log10, x)


def text_digest(text: str) -> str:
    """sha256 (hex) of a text's UTF-8 bytes."""
    return hashlib.sha256(text.encode()).hexdigest()


def json_digest(doc) -> str:
    """sha256 (hex) of a JSON document written with its keys sorted: the same for the same values
    whatever the order they were built in."""
    return text_digest(json.dumps(doc, sort_keys=True))
