"""Errors of the machine side: devices that cannot be reached and jobs that stopped.

Each class also inherits the builtin it refines. `exit_code` is the status the CLI returns, and
`resume` (when not None) says where a stopped job can go on: `FROM=resume.line`.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Resume:
    """Where a stopped job goes on: the first 1-based line of the sheet's file not yet done.

    `position` is the tool position (mm, work coordinates for G-code; device units for HPGL and
    GPGL) to move to before that line, when the line was partly done (a feed hold mid-move).
    """
    line: int
    position: tuple[float, ...] | None = None
    sheet: str | None = None

    def hint(self) -> str:
        sheet = f" SHEET={self.sheet}" if self.sheet else ""
        return f"resume with FROM={self.line}{sheet}"


class MachineError(Exception):
    """Base of every error the machine side raises on purpose."""

    exit_code = 1

    def __init__(self, message: str, *, resume: Resume | None = None):
        super().__init__(message)
        self.message = message
        self.resume = resume

    def __str__(self) -> str:
        if self.resume is None:
            return self.message
        return f"{self.message}; {self.resume.hint()}"


class JobError(MachineError, ValueError):
    """A job folder, sheet choice or job file that cannot be streamed (nothing was sent)."""

    exit_code = 2


class LineTooLong(JobError):
    """A G-code line longer than GRBL's 80-character line buffer (refused before sending)."""


class DeviceNotFound(MachineError, FileNotFoundError):
    """No device at the port, or no USB device with the profile's vendor/product ids."""

    exit_code = 3


class DevicePermission(MachineError, PermissionError):
    """The device exists but this user may not open it; the message says how to fix it."""

    exit_code = 3


class BackendMissing(MachineError, OSError):
    """pyusb found no libusb backend; the message says what to install."""

    exit_code = 3


class DeviceBusy(MachineError, OSError):
    """The device is running something else (another sender, a job in progress)."""

    exit_code = 3


class SettingsMismatch(MachineError, ValueError):
    """A firmware setting the job needs is wrong (GRBL $32=1 for lasers); nothing was sent."""

    exit_code = 3


class DeviceTimeout(MachineError, TimeoutError):
    """The device stopped answering (or held flow control) for longer than the timeout."""

    exit_code = 5


class DeviceDisconnected(MachineError, ConnectionError):
    """The port or USB device went away (cable, power, reset)."""

    exit_code = 5


class StreamFault(MachineError, RuntimeError):
    """The device reported a fault for a line (GRBL error:N or ALARM:N, no media, a reset).

    `line` is the 1-based line (or command) of the file, `text` its text, `code` the device's
    code ("error:20", "ALARM:1", "status 2") and `meaning` what the firmware documents for it.
    """

    exit_code = 4

    def __init__(self, message: str, *, line: int | None = None, text: str = "",
                 code: str = "", meaning: str = "", resume: Resume | None = None):
        super().__init__(message, resume=resume)
        self.line, self.text, self.code, self.meaning = line, text, code, meaning


class Aborted(MachineError):
    """The user stopped the job (Ctrl-C); the device was stopped cleanly."""

    exit_code = 130
