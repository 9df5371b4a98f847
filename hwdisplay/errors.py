"""The exception types the command line turns into one-line error messages: bad input and failed devices.

Both name what is wrong in the library's terms: a file, or a field (a parameter's name, e.g. ``ray_budget``) and
its value; the command line writes each field the error names (:attr:`FieldsNamed.fields`) as the option that
sets it (``--ray-budget``, :func:`hwdisplay.cli.in_options`).
"""

from __future__ import annotations


class FieldsNamed(Exception):
    """An error whose message names fields of the library (``field=``), which the command line writes as options.

    Parameters
    ----------
    message
        What is wrong, naming each of ``field`` as written there (e.g. ``"batch must be >= 1, got 0"``).
    field
        The field, or fields, the message names (``None``: it names none): each entry is the next place the
        message names it (a field named twice as a field is given twice).
    """

    def __init__(self, message: str = "", *, field: str | tuple[str, ...] | None = None) -> None:
        super().__init__(message)
        self.fields: tuple[str, ...] = (field,) if isinstance(field, str) else tuple(field or ())

    def __reduce__(self):  # a render worker's error reaches the command line with its fields
        return _rebuilt, (type(self), str(self), self.fields)


def _rebuilt(kind: type[FieldsNamed], message: str, fields: tuple[str, ...]) -> FieldsNamed:
    return kind(message, field=fields)


class InputError(FieldsNamed, ValueError):
    """Bad input from the user: a file, a shape, a value or an option (:class:`FieldsNamed`).

    The command line prints the message on one line and exits with status 2.
    """


class FieldWarning(FieldsNamed, UserWarning):
    """A warning about the input whose message names fields (:class:`FieldsNamed`); the command line prints it
    as one ``hwdisplay: warning:`` line, the fields written as options."""


class DeviceError(FieldsNamed, RuntimeError):
    """A device failed or is missing: no OpenGL, no display, a window or transport that failed mid-run
    (:class:`FieldsNamed`).

    The command line prints the message on one line and exits with status 1; the device has been put back
    in a safe state (windows closed, desktop restored) before this is raised.
    """
