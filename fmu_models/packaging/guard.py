"""The FMI state machine on the importer's side: every call an FMPy instance makes is checked and
its status followed, so that no call the standard forbids is made, on any error path.

FMPy routes every C call of an instance through one method (``_call``); :func:`guard` replaces it
on one instance by :meth:`CallGuard.call`, which

* refuses a call the instance's state does not allow (no C call is made) with a one-line
  :class:`FMUCallError`;
* makes the call, timing it (:attr:`CallGuard.call_in_progress`, for a watchdog in another
  thread or process);
* moves the state after the returned status and raises a one-line :class:`FMUCallError`
  (:class:`FMUFatalError` for Fatal) naming the FMU file, the call and the status for
  anything worse than Warning.

States and the calls they allow (FMI 2.0.5 sec. 2.1.3 and tables 3.2.4 / 4.2.4; FMI 3.0.2
sec. 2.2.3 "Status Returned by Functions" and 2.3 "State Machine")::

    state             entered by                               allowed calls
    ----------------  ---------------------------------------  ------------------------------------------
    instantiated      fmiNInstantiate*, fmiNReset              setters, setup/enter initialization,
                                                               reset, free, FMU state, info
    initialization    fmiNEnterInitializationMode              + getters, exit initialization
    initialized       fmiNExitInitializationMode               everything (doStep, ME calls, terminate)
    terminated        fmiNTerminate                            getters, reset, free, FMU state, info
    step failed       Discard (FMI 2 doStep: stepFailed;       getters, status, terminate (if it was
                      FMI 3 and other calls: the FMU is in     initialized), reset, free, FMU state, info
                      its previous state, the importer stops)
    step in progress  FMI 2 doStep returned Pending            fmi2CancelStep (called at once), status
    step canceled     fmi2CancelStep                           reset, free, FMU state, info
    error             Error (FMI 3: Terminated after Error)    reset, free, set/free FMU state, info
    fatal             Fatal, or a status the standard does     nothing, for any instance of this FMU in
                      not define                               this process (new ones are refused)
    freed             fmiNFreeInstance                         nothing

("info": fmiNGetVersion, fmi2GetTypesPlatform, fmiNSetDebugLogging, fmi3GetNumberOf*; "FMU state":
set and free a saved FMU state, the standard's other way back from Error.) Warning changes
nothing. After Fatal the instance is neither freed nor its library unloaded: that is a call too,
and the standard allows none.
"""

from __future__ import annotations

import threading
import time
import weakref
from ctypes import c_int
from pathlib import Path

from fmpy.fmi1 import FMICallException

__all__ = ["FMUCallError", "FMUFatalError", "FMUTimeoutError", "CallGuard", "calls_in_progress", "guard", "release",
           "STATUS_NAMES"]

STATUS_NAMES = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}


def status_label(status) -> str:
    """``"fatal (status 4)"``, ``"status 7 (not an FMI status)"``."""
    if status in STATUS_NAMES:
        return f"{STATUS_NAMES[status]} (status {status})"
    return f"status {status!r} (not an FMI status)"


class FMUCallError(FMICallException, RuntimeError):
    """An FMI call that failed or was not made, in one line naming the FMU file, the call and the
    status. A subclass of FMPy's :class:`fmpy.fmi1.FMICallException` (``function``, ``status``)
    and of :class:`RuntimeError`.

    Parameters
    ----------
    fmu : str
        The FMU file's name.
    call : str
        The FMI function, e.g. ``"fmi2DoStep"``.
    status : int or None
        The returned status; None if the call was not made or returns no status.
    message : str
        The whole one-line message.
    state : str, optional
        The instance's state after the call (see the module docstring).
    """

    def __init__(self, fmu: str, call: str, status, message: str, state: str = ""):
        Exception.__init__(self, " ".join(str(message).split()))
        self.fmu, self.function, self.call, self.status, self.state = fmu, call, call, status, state

    def __reduce__(self):  # picklable (worker processes send it back)
        return type(self), (self.fmu, self.call, self.status, str(self), self.state)


class FMUFatalError(FMUCallError):
    """The FMU returned Fatal (or an undefined status): no function of any of its instances may be
    called again in this process.

    Parameters
    ----------
    fmu, call, status, message, state
        As in :class:`FMUCallError`.
    """


class FMUTimeoutError(FMUCallError):
    """An FMI call that did not return within a time limit (raised by a watchdog: an FMI call
    cannot be interrupted, so the process that made it has to be killed).

    Parameters
    ----------
    fmu : str
        The FMU file's name.
    call : str
        The FMI function in progress (see :attr:`CallGuard.call_in_progress`), or a description
        such as ``"step"`` if not known.
    elapsed : float
        Seconds the call had been running.
    limit : float
        The limit (s).
    what : str, default="the worker process was killed"
        What was done about it.
    _message : str, optional
        The finished message (used when the error is unpickled).
    """

    def __init__(self, fmu: str, call: str, elapsed: float, limit: float, what: str = "the worker process was killed",
                 _message: str | None = None):
        msg = _message or (f"{fmu}: {call} did not return within {limit:.3g} s (running for {elapsed:.3g} s): {what}")
        super().__init__(fmu, call, None, msg, "hung")
        self.elapsed, self.limit = float(elapsed), float(limit)

    def __reduce__(self):
        return type(self), (self.fmu, self.call, self.elapsed, self.limit, "", str(self))


# --------------------------------------------------------------------------- call categories
def category(call: str) -> str:
    """The category of an FMI function for the state table (module docstring)."""
    name = call[4:]  # without "fmi2" / "fmi3"
    if name.startswith("Instantiate"):
        return "instantiate"
    if name == "FreeInstance":
        return "free"
    if name == "Reset":
        return "reset"
    if name == "Terminate":
        return "terminate"
    if name == "CancelStep":
        return "cancel"
    if name == "DoStep":
        return "step"
    if name in ("GetVersion", "GetTypesPlatform", "SetDebugLogging") or name.startswith("GetNumberOf"):
        return "info"
    if name in ("SetFMUstate", "SetFMUState", "FreeFMUstate", "FreeFMUState"):
        return "state"
    if call.startswith("fmi2") and name.endswith("Status"):
        return "status"
    if name.startswith("Get") or name.startswith("Serialize") or name.startswith("SerializedFMU"):
        return "get"
    if name.startswith("Set") and name not in ("SetTime", "SetContinuousStates", "SetupExperiment"):
        return "set"
    return "sim"


_RANK = {None: 0, "discard": 1, "canceled": 2, "pending": 3, "error": 4, "fatal": 5}

#: (modelIdentifier, token) of every FMU that returned Fatal in this process -> the message.
_FATAL: dict[tuple, str] = {}
_LIVE: "weakref.WeakSet[CallGuard]" = weakref.WeakSet()
_LOCK = threading.Lock()


class CallGuard:
    """The importer-side state of one FMPy instance (module docstring).

    Parameters
    ----------
    fmu : str or Path
        The FMU file (its name is used in messages).
    version : {2, 3}
    key : tuple
        Identifies the FMU for the Fatal rule (all instances of one FMU).
    """

    def __init__(self, fmu, version: int, key: tuple):
        self.fmu = Path(fmu).name
        self.version = int(version)
        self.key = key
        self.mode = "start"          # start, instantiated, initialization, initialized, terminated, freed
        self.failure: str | None = None  # discard, pending, canceled, error, fatal
        self.cause = ""              # what put it into its failure state
        self.warnings = 0
        self._busy: tuple | None = None
        self._raw = None
        with _LOCK:
            _LIVE.add(self)

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> str:
        """One of the states of the module docstring."""
        if self.failure is None:
            return {"initialization": "initialization mode"}.get(self.mode, self.mode)
        return {"discard": "step failed", "pending": "step in progress", "canceled": "step canceled"}.get(
            self.failure, self.failure)

    @property
    def call_in_progress(self):
        """``(call, seconds running)`` of the FMI call in progress, or None. Safe to read from
        another thread (an FMI call releases the GIL): a watchdog's view of a hung FMU."""
        busy = self._busy
        return None if busy is None else (busy[0], time.monotonic() - busy[1])

    @property
    def usable(self) -> bool:
        """True while simulation calls are allowed (no failure, instance not terminated or freed)."""
        return self.failure is None and self.mode in ("instantiated", "initialization", "initialized")

    def allowed(self, call: str) -> bool:
        """Whether the standard allows the importer to call ``call`` now.

        Parameters
        ----------
        call : str
            The FMI function name (e.g. ``"fmi2DoStep"``).
        """
        cat = category(call)
        if self.failure == "fatal" or self.mode == "freed" or self.key in _FATAL:
            return False
        if self.mode == "start":
            return cat in ("instantiate", "info")
        if cat == "instantiate":
            return False
        f = self.failure
        if f == "pending":
            return cat in ("cancel", "status")
        if f in ("error", "canceled"):
            return cat in ("reset", "free", "state", "info")
        if cat == "terminate":
            return self.mode == "initialized"
        if f == "discard":
            return cat in ("get", "status", "reset", "free", "state", "info")
        if cat in ("step", "status"):
            return self.mode == "initialized"
        if cat == "cancel":
            return False
        if self.mode == "terminated":
            return cat in ("get", "reset", "free", "state", "info")
        return True

    def _fail(self, failure: str, cause: str) -> None:
        if _RANK[failure] > _RANK[self.failure]:
            self.failure, self.cause = failure, cause

    def refusal(self, call: str) -> FMUCallError:
        """The error for a call :meth:`allowed` refuses (no C call is made).

        Parameters
        ----------
        call : str
            The FMI function name.
        """
        fatal = _FATAL.get(self.key)
        if fatal and self.failure != "fatal":
            self.failure, self.cause = "fatal", fatal
        why = f" after {self.cause}" if self.cause else ""
        cls = FMUFatalError if self.failure == "fatal" else FMUCallError
        extra = " (the standard allows no further call to this FMU in this process)" if self.failure == "fatal" else ""
        return cls(self.fmu, call, None, f"{self.fmu}: {call} not called: the instance is in state "
                   f"{self.state}{why}{extra}", self.state)

    # ------------------------------------------------------------------ the call
    def call(self, raw, fname: str, *args):
        """Make the FMI call ``fname`` of ``raw`` if allowed; follow its status.

        Parameters
        ----------
        raw : fmpy instance
            The FMPy FMU2Slave / FMU3Slave / FMU2Model / FMU3Model.
        fname : str
            The FMI function name.
        *args
            Its arguments.
        """
        if not self.allowed(fname):
            raise self.refusal(fname)
        f = raw._functions[fname]
        self._busy = (fname, time.monotonic())
        try:
            res = f(*args)
        finally:
            self._busy = None
        if raw.fmiCallLogger is not None:
            raw._log_fmi_args(fname, f.argnames, f.argtypes, args, f.restype, res)
        cat = category(fname)
        if cat == "instantiate":
            if not res:
                raise FMUCallError(self.fmu, fname, None, f"{self.fmu}: {fname} returned NULL (the FMU could not be "
                                   f"instantiated; see its log)", self.state)
            self.mode = "instantiated"
            return res
        if f.restype != c_int:  # void (fmiNFreeInstance) and the string getters
            if cat == "free":
                self.mode = "freed"
            return res
        return self._after(raw, fname, cat, int(res))

    def _after(self, raw, fname: str, cat: str, status: int) -> int:
        if status in (0, 1):
            self.warnings += status
            if cat == "reset":
                self.mode, self.failure, self.cause = "instantiated", None, ""
            elif cat == "terminate":
                self.mode = "terminated"
            elif fname.endswith("EnterInitializationMode"):
                self.mode = "initialization"
            elif fname.endswith("ExitInitializationMode"):
                self.mode = "initialized"
            elif cat == "state" and "Set" in fname:
                self.failure, self.cause = None, ""
            elif cat == "cancel":
                self.failure = "canceled"
            return status
        label = status_label(status)
        cause = f"{fname} returned {label}"
        detail = ""
        if status == 2:
            self._fail("discard", cause)
        elif status == 3:
            self._fail("error", cause)
        elif status == 5 and self.version == 2 and cat == "step":
            self._fail("pending", cause)
            detail = ", but no asynchronous step was asked for"
            try:  # the only way out of step in progress
                raw.fmi2CancelStep(raw.component)
                detail += ": the step was canceled"
            except FMUCallError as exc:
                detail += f": fmi2CancelStep then returned {STATUS_NAMES.get(exc.status, exc.status)}"
        else:  # Fatal, or a status the standard does not define: nothing is safe any more
            self.failure, self.cause = "fatal", cause
            with _LOCK:
                _FATAL[self.key] = f"{cause} (an instance of {self.fmu})"
                for other in list(_LIVE):
                    if other is not self and other.key == self.key and other.mode != "freed":
                        other.failure, other.cause = "fatal", _FATAL[self.key]
            raise FMUFatalError(self.fmu, fname, status, f"{self.fmu}: {fname} returned {label}: the FMU is "
                                f"corrupted, no further call is made to it (the standard allows none; start a new "
                                f"process to use it again)", self.state)
        raise FMUCallError(self.fmu, fname, status, f"{self.fmu}: {fname} returned {label}{detail} "
                           f"(state now {self.state})", self.state)


def calls_in_progress() -> list[tuple[str, str, float]]:
    """Every FMI call in progress in this process, in any thread: a watchdog's view.

    Returns
    -------
    list of (str, str, float)
        (FMU file name, FMI function, seconds running) per call.
    """
    with _LOCK:
        guards = list(_LIVE)
    out = []
    for g in guards:
        busy = g.call_in_progress
        if busy is not None:
            out.append((g.fmu, busy[0], busy[1]))
    return out


def guard(raw, fmu, md) -> CallGuard:
    """Route every FMI call of the FMPy instance ``raw`` through a new :class:`CallGuard`
    (before ``raw.instantiate()``).

    Parameters
    ----------
    raw : fmpy.fmi2.FMU2Slave or FMU2Model or fmpy.fmi3.FMU3Slave or FMU3Model
        Loaded, not yet instantiated.
    fmu : str or Path
        The FMU file.
    md : fmpy.model_description.ModelDescription

    Returns
    -------
    CallGuard
        Also ``raw._guard``.

    Raises
    ------
    FMUFatalError
        If an instance of this FMU returned Fatal earlier in this process.
    """
    g = CallGuard(fmu, 2 if md.fmiVersion == "2.0" else 3, (raw.modelIdentifier, md.guid))
    if g.key in _FATAL:
        g.mode = "freed"
        raise FMUFatalError(g.fmu, "instantiate", None, f"{g.fmu}: not instantiated: {_FATAL[g.key]} earlier in this "
                            f"process, and the standard allows no further call to the FMU (start a new process)")
    raw._call = lambda fname, *args: g.call(raw, fname, *args)
    raw._guard = g
    return g


def release(raw, g: CallGuard) -> list[str]:
    """End an instance with only the calls its state allows: terminate if initialized (and not
    failed worse than Discard), then free the instance and unload the library if allowed (not
    after Fatal, not while a step is in progress), and nothing while another thread is in a call
    of the instance. Never raises.

    Parameters
    ----------
    raw : fmpy instance
        The FMPy instance.
    g : CallGuard
        Its guard.

    Returns
    -------
    list of str
        The FMI functions called.
    """
    made = []
    if g.call_in_progress is not None:  # a call hangs in another thread: no second call at the same time
        return made
    term = f"fmi{g.version}Terminate"
    if g.mode == "initialized" and g.allowed(term):
        made.append(term)
        try:
            raw.terminate()
        except Exception:  # noqa: BLE001 - freeing anyway if the state allows it
            pass
    free = f"fmi{g.version}FreeInstance"
    if g.mode != "start" and g.allowed(free):
        made.append(free)
        try:
            raw.freeInstance()  # fmiNFreeInstance, then the library is unloaded
        except Exception:  # noqa: BLE001
            pass
    elif g.mode == "start" and g.failure is None and g.key not in _FATAL:
        try:  # never instantiated (instantiation returned NULL): only the library to unload
            raw.freeLibrary()
        except Exception:  # noqa: BLE001
            pass
    g.mode = "freed"
    return made
