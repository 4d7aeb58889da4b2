"""JSON text byte-identical to what the C++ side writes with nlohmann::json.

The package's config.json and manifest.json are `dump(2)` of an object with
sorted keys plus a trailing newline; the safetensors header is the compact
`dump()`. Python's `json` module differs from nlohmann in how it prints
floats (repr switches to exponent notation one decade later) and cannot be
told otherwise when indenting, so this module serializes by hand.

Floats follow nlohmann's rules: the shortest digits that read back as the
same double, fixed notation when the decimal point position n satisfies
-4 < n <= 15, else `d.ddde+XX`; a float with no fraction ends in `.0`.
"""

import decimal
import json
import math

import numpy as np

__all__ = ["dumps_indented", "dumps_compact", "shortest_float32"]


def shortest_float32(value):
    """The double with the fewest significant digits that converts to the
    same float32 as `value` (config.cc's ShortestDouble)."""
    f = np.float32(value)
    if not np.isfinite(f):
        raise ValueError(f"{value!r} is not a finite 32-bit float")
    with np.errstate(over="ignore"):
        for digits in range(1, 10):
            text = "%.*g" % (digits, float(f))
            candidate = float(text)
            if np.float32(candidate) == f:
                return candidate
    return float(f)


def _float_text(d):
    if not math.isfinite(d):
        raise ValueError(f"JSON cannot hold {d!r}")
    if d == 0.0:
        return "-0.0" if math.copysign(1.0, d) < 0 else "0.0"
    sign, digits, exponent = decimal.Decimal(repr(d)).as_tuple()
    digit_text = "".join(map(str, digits)).rstrip("0") or "0"
    # Decimal: value = digits * 10^exponent; strip the zeros we removed.
    exponent += len(digits) - len(digit_text)
    k = len(digit_text)
    n = k + exponent  # value = 0.d1d2... * 10^n
    prefix = "-" if sign else ""
    if k <= n <= 15:
        return prefix + digit_text + "0" * (n - k) + ".0"
    if 0 < n <= 15:
        return prefix + digit_text[:n] + "." + digit_text[n:]
    if -4 < n <= 0:
        return prefix + "0." + "0" * (-n) + digit_text
    e = n - 1
    mantissa = digit_text if k == 1 else digit_text[0] + "." + digit_text[1:]
    return prefix + mantissa + ("e-" if e < 0 else "e+") + "%02d" % abs(e)


def _scalar_text(value):
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return _float_text(float(value))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    raise TypeError(f"cannot serialize {type(value).__name__} {value!r}")


def _indented(value, indent, level, out):
    pad = " " * (indent * (level + 1))
    end_pad = " " * (indent * level)
    if isinstance(value, dict):
        if not value:
            out.append("{}")
            return
        out.append("{\n")
        for i, key in enumerate(sorted(value)):
            if not isinstance(key, str):
                raise TypeError(f"object key {key!r} is not a string")
            out.append(pad + json.dumps(key, ensure_ascii=False) + ": ")
            _indented(value[key], indent, level + 1, out)
            out.append(",\n" if i + 1 < len(value) else "\n")
        out.append(end_pad + "}")
    elif isinstance(value, (list, tuple)):
        if not value:
            out.append("[]")
            return
        out.append("[\n")
        for i, item in enumerate(value):
            out.append(pad)
            _indented(item, indent, level + 1, out)
            out.append(",\n" if i + 1 < len(value) else "\n")
        out.append(end_pad + "]")
    else:
        out.append(_scalar_text(value))


def dumps_indented(value, indent=2):
    """nlohmann `dump(indent)` with sorted keys (no trailing newline)."""
    out = []
    _indented(value, indent, 0, out)
    return "".join(out)


def dumps_compact(value):
    """nlohmann `dump()` with sorted keys."""
    if isinstance(value, dict):
        return "{" + ",".join(
            json.dumps(k, ensure_ascii=False) + ":" + dumps_compact(value[k])
            for k in sorted(value)) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(dumps_compact(v) for v in value) + "]"
    return _scalar_text(value)
