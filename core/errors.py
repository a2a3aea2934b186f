"""The one base of user errors: a problem with what the user handed the stack.

A file, key, option or payload that is wrong raises a subclass of ``UserError`` with a message
naming the file and the key; ``host/cli.py`` turns every one into a single ``smallsize: error:``
line and exit status 2. Faults in the stack itself are not user errors and keep their tracebacks.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user (file, key, option, payload); the message names where."""
