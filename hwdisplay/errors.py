"""The exception types the command line turns into one-line error messages: bad input and failed devices."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: a file, a shape, a value or an option.

    The message names the offending file or option and what is wrong with it; the command line prints it
    on one line and exits with status 2.
    """


class DeviceError(RuntimeError):
    """A device failed or is missing: no OpenGL, no display, a window or transport that failed mid-run.

    The command line prints the message on one line and exits with status 1; the device has been put back
    in a safe state (windows closed, desktop restored) before this is raised.
    """
