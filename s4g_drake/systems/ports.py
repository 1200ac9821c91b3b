"""Type-checked reads of abstract input ports that carry Python values.

pydrake holds a value of a class it has no binding for (a dataclass, a numpy array, None) as a
Value[object]: a port declared with one accepts any Python object, from FixValue or from any other
Value[object] output it is connected to, and `Eval` returns that object unchecked. Values of bound C++
types (PointCloud, RigidTransform, ImageDepth32F, a list of RigidTransforms) are checked by pydrake
itself: FixValue raises a TypeError, Connect a RuntimeError.

So every system of the package declares a Python-valued port with a default instance of its type (never
None: a port that may carry nothing carries an empty value of that type, e.g.
`selection.EMPTY_SELECTION`) and reads it through `eval_as`, which raises a TypeError naming the port and
both types when it gets another one. The check runs where the system reads the input, in the output's
calculation or the event that reads it, not when the value is fixed or the ports are connected.
"""

from __future__ import annotations

from typing import TypeVar

from pydrake.systems.framework import Context, InputPort

T = TypeVar("T")


def eval_as(port: InputPort, context: Context, expected: type[T]) -> T:
    """The port's value in `context`; a TypeError when it is not an instance of `expected`."""
    value = port.Eval(context)
    if not isinstance(value, expected):
        raise TypeError(f"{port.GetFullDescription()} takes a {expected.__name__}, got a {type(value).__name__}")
    return value
