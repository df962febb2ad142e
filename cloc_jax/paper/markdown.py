"""Formatting for ``report.md``: numbers, table cells and lookups into the nested report dict."""

from __future__ import annotations

__all__ = ["get", "fmt", "escape", "variant_label"]


def get(d, *keys, default=None):
    """``d[k0][k1]...``, or ``default`` where a key is missing or a value is None."""
    for k in keys:
        if not isinstance(d, dict) or k not in d or d[k] is None:
            return default
        d = d[k]
    return d


def fmt(x, nd=1):
    """``x`` with ``nd`` decimals (general format for very small or large values); ``"n/a"`` for None."""
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    x = float(x)
    if x != 0 and (abs(x) < 10 ** (-nd) or abs(x) >= 1e5):
        return f"{x:.{max(nd, 2)}g}"
    return f"{x:.{nd}f}"


def escape(s):
    """``s`` safe inside a Markdown table cell."""
    return str(s).replace("|", "\\|")


def variant_label(variants, v) -> str:
    """A variant's label for a Markdown table (its name where it has none)."""
    return escape(get(variants, v, "label") or v)
