"""Frozen dataclasses registered as JAX pytrees (the idea of ``equinox.Module``, small).

Fields marked ``static`` (shape-deciding values such as a filter order) go into the
treedef; every other field is a leaf, so ``jax.grad`` of a function of the object returns
an object of the same type.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def static(**kwargs):
    """A dataclass field that is part of the tree structure, not a leaf."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and a pytree.

    Unflattening bypasses ``__init__`` (which validates), so transformed or batched leaves
    (tracers, stacked arrays from ``vmap``) rebuild the object unchanged.
    """
    init = cls.__dict__.get("__init__")
    cls = dataclasses.dataclass(frozen=True, eq=False, init=init is None)(cls)
    fields = dataclasses.fields(cls)
    data = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten(obj):
        children = tuple(getattr(obj, k) for k in data)
        aux = tuple(getattr(obj, k) for k in meta)
        return children, aux

    def flatten_with_keys(obj):
        children = tuple((jax.tree_util.GetAttrKey(k), getattr(obj, k)) for k in data)
        aux = tuple(getattr(obj, k) for k in meta)
        return children, aux

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for k, v in zip(data, children):
            object.__setattr__(obj, k, v)
        for k, v in zip(meta, aux):
            object.__setattr__(obj, k, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    cls._unchecked = classmethod(lambda c, **kw: unflatten(tuple(kw[k] for k in meta), tuple(kw[k] for k in data)))
    return cls


def strong_leaves(tree):
    """``tree`` with every leaf a jax array of its own dtype, never weakly typed.

    ``jnp.asarray(1.0)`` or ``1.0 / x`` give weakly typed scalars, and a jitted function compiles
    once per weak/strong variant of its arguments: normalising first lets loops built in different
    ways (``make_loop``, ``Loop.replace(kp=...)``) share one compiled program. Concrete leaves only."""
    def strong(x):
        if isinstance(x, jax.Array) and not x.weak_type:
            return x
        return jnp.asarray(np.asarray(x), jnp.result_type(x))  # a transfer: no eager kernel to compile

    return jax.tree_util.tree_map(strong, tree)


def replace(obj, **changes):
    """A copy of ``obj`` with fields changed (like ``dataclasses.replace``)."""
    return dataclasses.replace(obj, **changes)
