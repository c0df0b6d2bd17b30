"""One convention for the status every result carries.

Every stage result that can degrade has a field named ``status``: an int32 array of **bit flags**, 0 meaning
everything went as asked. Each module declares its flags once, as a :class:`StatusFlags` whose members are
powers of two with a message each; traced code ORs them together (``jnp.where(cond, FLAG, 0) | ...``) and the host
side turns a status into names and messages for errors, logs and the CLI's JSON::

    STATUS = StatusFlags("pcam", DARK_SAMPLE="the sample cell was darker than min_sample: denominator clamped",
                         ALL_FLOOR="every cell is floor")
    DARK_SAMPLE, ALL_FLOOR = STATUS.DARK_SAMPLE, STATUS.ALL_FLOOR      # 1, 2
    STATUS.names(3)     # ("DARK_SAMPLE", "ALL_FLOOR")
    STATUS.messages(3)  # ("the sample cell was ...", "every cell is floor")

A status is never a reason to return NaN: the stage masks what it cannot compute, sets its flag and returns finite
values (its docstring says which).
"""

from __future__ import annotations

import numpy as np

OK = 0


class StatusFlags:
    """Named bit flags of one stage, in declaration order: the first is ``1``, the next ``2``, ...

    Args:
      stage: short name of the stage (used in :meth:`describe`).
      **flags: ``NAME="message"`` pairs, in bit order.
    """

    def __init__(self, stage: str, **flags: str):
        if len(flags) > 31:
            raise ValueError(f"flags: at most 31 bits fit an int32 status, got {len(flags)}")
        self.stage = stage
        self._messages = dict(flags)
        self._bits = {name: 1 << i for i, name in enumerate(flags)}
        for name, bit in self._bits.items():
            setattr(self, name, bit)

    def __iter__(self):
        return iter(self._bits.items())

    def __len__(self) -> int:
        return len(self._bits)

    @property
    def all(self) -> int:
        """Every flag of this stage ORed together."""
        return sum(self._bits.values())

    def names(self, status) -> tuple[str, ...]:
        """Names of the flags set in one status (host side; ``int`` or a 0-d array)."""
        s = int(np.asarray(status))
        return tuple(name for name, bit in self._bits.items() if s & bit)

    def messages(self, status) -> tuple[str, ...]:
        """Messages of the flags set in one status (host side)."""
        return tuple(self._messages[n] for n in self.names(status))

    def describe(self, status) -> str:
        """``"ok"`` or ``"stage: message; message"`` (host side)."""
        msgs = self.messages(status)
        return "ok" if not msgs else f"{self.stage}: " + "; ".join(msgs)

    def to_json(self, status) -> list[str]:
        """Flag names as a JSON-ready list (empty when ok)."""
        return list(self.names(status))
