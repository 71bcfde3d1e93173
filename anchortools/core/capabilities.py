"""What a fitted model can do beyond the estimator contract, as protocols checked at run time.

Code that saves, exports or controls a model asks for a capability, never for a class:
``isinstance(model, SavesArrays)``, ``isinstance(model, CasadiForm)``. Any estimator that
implements the methods has the capability (the anchored predictors, N4SID, DMDc, EDMDc, SINDYc
and the MLP direct model have the state-space form, all but SINDYc the saved form; with a
``history`` the baselines are delay-embedded, :mod:`anchortools.models.baselines._embedding`).

**State-space form** (:class:`CasadiForm`). A model carries an internal state ``z`` (n_z,) that
is not always the measured state ``x`` (n_x,):

======================  ======================================  ==============================
model                   z                                       y = h(z)
======================  ======================================  ==============================
memoryless              the state x (n_z = n_x)                 z
latent (N4SID)          the latent state s (n_z = order)        unscaled ``C s + e``
delay-embedded (h > 0)  ``[y_k; ...; y_{k-h}; u_{k-1}; ...;      ``z[:n_x]``
                        u_{k-h}]``, physical units
======================  ======================================  ==============================

``casadi_step(z, u)`` is ``z_{k+1}`` and ``casadi_output(z)`` is ``y_k``, both CasADi
expressions of column vectors in physical input units; ``encode(x, past)`` builds ``z`` from
measurements, vectorised over rows: ``x`` (m, n_x) the newest measured state and ``past``
either None (the plant at rest at ``x`` with zero input before it: the convention of
``rollout(x0, u)``) or ``(x_past, u_past)`` with ``x_past`` (m, h, n_x) and ``u_past``
(m, h, n_u), oldest first, ``u_past[:, -1]`` the input applied just before ``x``. Iterating
``casadi_step`` from ``encode(x0)`` and mapping with ``casadi_output`` reproduces
``rollout(x0, u)`` to round-off.

**Saving** (:class:`SavesArrays`). ``get_arrays()`` returns the fit as named float64/int64 arrays;
``array_shapes(params, n_x, n_u)`` (a class method) gives the shapes they must have for the
JSON parameters ``params``, so a saved file is checked before anything is decompressed (a
``None`` dimension is free, shared by every array of the same prefix before ``/``; the last
entry of each tuple is the dtype kind, ``"f"`` or ``"i"``); ``set_arrays(arrays, n_x, n_u)``
restores the fit on an instance built from those parameters.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["CasadiForm", "SavesArrays", "rest_history"]


@runtime_checkable
class CasadiForm(Protocol):
    """A fitted model in state-space form with CasADi expressions (module docstring)."""

    @property
    def n_z_(self) -> int:
        """Size of the internal state z."""

    def casadi_step(self, z, u):
        """The next internal state.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_z x 1)
        """

    def casadi_output(self, z):
        """The output (the predicted measured state) of an internal state.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state.

        Returns
        -------
        casadi expression (n_x x 1), physical units
        """

    def encode(self, x, past=None) -> np.ndarray:
        """The internal state from measurements.

        Parameters
        ----------
        x : array (m, n_x)
            Newest measured states.
        past : tuple (x_past (m, h, n_x), u_past (m, h, n_u)) or None
            Their past, oldest first; None: at rest at ``x`` with zero input.

        Returns
        -------
        array (m, n_z)
        """


@runtime_checkable
class SavesArrays(Protocol):
    """A fitted model whose fit is a set of named numeric arrays (module docstring)."""

    def get_arrays(self) -> dict:
        """The fit, name -> float64 or int64 array."""

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """The shapes :meth:`get_arrays` returns.

        Parameters
        ----------
        params : dict
            JSON parameters of the model.
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, kind)``.
        """

    def set_arrays(self, arrays: dict, n_x: int, n_u: int):
        """Restore the fit. Returns self.

        Parameters
        ----------
        arrays : dict
            Output of :meth:`get_arrays`.
        n_x, n_u : int
            State and input sizes.
        """


def rest_history(x, history: int, n_u: int) -> tuple[np.ndarray, np.ndarray]:
    """The past of a plant at rest at ``x`` with zero input: ``x_past`` (m, h, n_x) repeats ``x``
    and ``u_past`` (m, h, n_u) is zero (the convention of ``rollout(x0, u)``).

    Parameters
    ----------
    x : array (m, n_x)
        Newest measured states.
    history : int
        Number of past samples h >= 0.
    n_u : int
        Number of inputs.

    Returns
    -------
    x_past : array (m, h, n_x)
    u_past : array (m, h, n_u)
    """
    x = np.asarray(x, dtype=float)
    return np.repeat(x[:, None, :], history, axis=1), np.zeros((x.shape[0], history, n_u))
