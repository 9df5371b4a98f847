"""The exception types the command line turns into one-line error messages: bad input and failed devices."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a file, a shape, a value or an option.

    The message names the offending file, or the field (a parameter's name, e.g. ``ray_budget``) and its value,
    and what is wrong with it; the command line prints it on one line and exits with status 2, the fields
    written as the options that set them (``--ray-budget``).

    Parameters
    ----------
    message
        What is wrong, naming each of ``field`` as written there (e.g. ``"batch must be >= 1, got 0"``).
    field
        The field, or fields, the message names (``None``: it names none): each entry is the next place the
        message names it (a field named twice as a field is given twice).
    """

    def __init__(self, message: str, *, field: str | tuple[str, ...] | None = None) -> None:
        super().__init__(message)
        self.fields: tuple[str, ...] = (field,) if isinstance(field, str) else tuple(field or ())

    def __reduce__(self):  # a render worker's error reaches the command line with its fields
        return _input_error, (str(self), self.fields)


def _input_error(message: str, fields: tuple[str, ...]) -> InputError:
    return InputError(message, field=fields)


class DeviceError(RuntimeError):
    """A device failed or is missing: no OpenGL, no display, a window or transport that failed mid-run.

    The command line prints the message on one line and exits with status 1; the device has been put back
    in a safe state (windows closed, desktop restored) before this is raised.
    """
