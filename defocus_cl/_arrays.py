"""What kind of array a value is, decided in one place (no pyopencl import needed)."""
from __future__ import annotations


def is_device_array(x) -> bool:
    """True for a ``pyopencl.array.Array`` (checked by module, so pyopencl is not imported)."""
    return type(x).__module__.split(".")[0] == "pyopencl" and hasattr(x, "get")
