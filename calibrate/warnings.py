"""Warnings as records: what was checked, of which sphere, the number behind it and its limit (core).

A warning is a :class:`QaWarning`: a ``code`` naming the check, the ``sphere`` it is about (None for
the session), the measured ``value`` against its ``limit`` where the check has one number, the
``where`` it was found (a shot's file; "" where the sphere or the session says enough) and the
``message`` a technician reads. Writers write the message (``str(w)``): summary.json and the
console read as they did when warnings were strings. ``"text" in w`` looks in the message too.

Two warnings are the same finding when their :attr:`QaWarning.key` -- (code, sphere, where) --
agrees, whatever their wording: :func:`merge_warnings` adds a finding once, however many times a
step reports it (a shot decoded twice says its note twice).
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class QaWarning:
    """One finding of a check (module docstring)."""
    code: str
    sphere: str | None = None
    value: float | None = None
    limit: float | None = None
    message: str
    where: str = ""

    @property
    def key(self) -> tuple[str, str | None, str]:
        """What the finding is about: (code, sphere, where)."""
        return self.code, self.sphere, self.where

    def __str__(self) -> str:
        return self.message

    def __contains__(self, text: str) -> bool:
        return text in self.message


def as_warning(w, *, code: str, sphere: str | None = None, where: str = "") -> QaWarning:
    """``w`` as a record: a QaWarning as it is, a message (a str from a module that says its findings
    as text: the session file's reader, the view-model fit) with this code."""
    if isinstance(w, QaWarning):
        return w
    return QaWarning(code=code, sphere=sphere, message=str(w), where=where)


def merge_warnings(base: Iterable[QaWarning], new: Iterable[QaWarning]) -> list[QaWarning]:
    """``base`` as it is, then each finding of ``new`` (:attr:`QaWarning.key`) not in it, once."""
    out = list(base)
    seen = {w.key for w in out}
    for w in new:
        if w.key not in seen:
            seen.add(w.key)
            out.append(w)
    return out


def unique(warnings: Iterable[QaWarning]) -> list[QaWarning]:
    """Each finding once, its first report, in order."""
    return merge_warnings((), warnings)


def messages(warnings: Iterable) -> list[str]:
    """The messages, in order (what summary.json and the console write)."""
    return [str(w) for w in warnings]
