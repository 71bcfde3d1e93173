"""Where the physical quantities of each sample point sit inside a state vector.

A plant's state ``x`` is a flat vector (``n_x`` entries). For a rod-like plant it is the
concatenation of ``n_points`` equally sized blocks, one per arc-length sample point, each
holding named fields (position, rotation matrix, ...). :class:`StateLayout` records that
structure so metrics, reports and recordings can pull backbone points, the tip position and
the tip rotation out of any plant's state without knowing the plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["StateLayout", "COSSERAT_FIELDS"]

#: Field order of one sample point of the Cosserat-rod state (24 numbers):
#: position p (3, world frame, m), rotation R (9, columns of the body frame in world
#: coordinates, stored column-major), internal force n (3, world, N), internal moment m
#: (3, world, N m), linear velocity q (3, body, m/s), angular velocity omega (3, body, rad/s).
COSSERAT_FIELDS: dict[str, int] = {"p": 3, "R": 9, "n": 3, "m": 3, "q": 3, "omega": 3}


@dataclass(frozen=True)
class StateLayout:
    """Block structure of a state vector.

    Parameters
    ----------
    n_x : int
        Length of the state vector.
    n_points : int, default=1
        Number of sample points; the state is ``n_points`` blocks of ``n_x // n_points``.
    fields : dict of str to int, default={}
        Name and size of each field inside one block, in storage order. Their sizes must sum
        to the block size. The names ``"p"`` (3-vector) and ``"R"`` (3x3 matrix, 9 numbers)
        give metrics access to positions and orientations.
    rotation_order : {"F", "C"}, default="F"
        How the 9 numbers of ``R`` are stored: ``"F"`` column-major (``R[:, 0]`` first),
        ``"C"`` row-major.
    arc_length : tuple of float, default=()
        Arc length of each sample point from the base (m), if the plant is a rod.
    state_names : tuple of str, default=()
        Optional names of the ``n_x`` state entries (for plants without points).
    """

    n_x: int
    n_points: int = 1
    fields: dict[str, int] = field(default_factory=dict)
    rotation_order: str = "F"
    arc_length: tuple[float, ...] = ()
    state_names: tuple[str, ...] = ()

    def __post_init__(self):
        if int(self.n_x) < 1 or int(self.n_points) < 1:
            raise ValueError(f"StateLayout needs n_x >= 1 and n_points >= 1, got {self.n_x}, {self.n_points}")
        if self.n_x % self.n_points:
            raise ValueError(f"StateLayout: n_x={self.n_x} is not a multiple of n_points={self.n_points}")
        if self.fields and sum(self.fields.values()) != self.block_size:
            raise ValueError(
                f"StateLayout: field sizes {dict(self.fields)} sum to {sum(self.fields.values())}, "
                f"expected the block size {self.block_size}"
            )
        for name, size in (("p", 3), ("R", 9)):
            if name in self.fields and self.fields[name] != size:
                raise ValueError(f"StateLayout: field {name!r} must have size {size}, got {self.fields[name]}")
        if self.rotation_order not in ("F", "C"):
            raise ValueError(f"StateLayout: rotation_order must be 'F' or 'C', got {self.rotation_order!r}")
        if self.arc_length and len(self.arc_length) != self.n_points:
            raise ValueError(
                f"StateLayout: arc_length has {len(self.arc_length)} entries, expected n_points={self.n_points}"
            )
        if self.state_names and len(self.state_names) != self.n_x:
            raise ValueError(f"StateLayout: {len(self.state_names)} state_names for n_x={self.n_x}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def cosserat(cls, n_points: int = 6, length: float = 0.4) -> "StateLayout":
        """Layout of the continuum-arm state: ``n_points`` equally spaced points from base
        (s = 0) to tip (s = length), 24 variables each, fields :data:`COSSERAT_FIELDS`.

        Parameters
        ----------
        n_points : int, default=6
            Number of sample points, base and tip included.
        length : float, default=0.4
            Arc length of the rod (m).

        Returns
        -------
        StateLayout
            ``n_x = 24 n_points``.
        """
        s = np.linspace(0.0, float(length), n_points)
        return cls(
            n_x=24 * n_points,
            n_points=n_points,
            fields=dict(COSSERAT_FIELDS),
            rotation_order="F",
            arc_length=tuple(float(v) for v in s),
        )

    @classmethod
    def flat(cls, n_x: int, state_names=()) -> "StateLayout":
        """Layout of a plant whose state has no point structure (e.g. a pendulum).

        Parameters
        ----------
        n_x : int
            Length of the state vector.
        state_names : sequence of str, default=()
            Optional names of the ``n_x`` state entries.

        Returns
        -------
        StateLayout
        """
        return cls(n_x=int(n_x), state_names=tuple(state_names))

    def to_dict(self) -> dict:
        """JSON-ready description (inverse of :meth:`from_dict`)."""
        return {
            "n_x": int(self.n_x),
            "n_points": int(self.n_points),
            "fields": {k: int(v) for k, v in self.fields.items()},
            "rotation_order": self.rotation_order,
            "arc_length": [float(v) for v in self.arc_length],
            "state_names": list(self.state_names),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "StateLayout":
        """Rebuild from :meth:`to_dict` output; ValueError if ``d`` is not such a description.

        Parameters
        ----------
        d : dict
            ``n_x`` and optionally ``n_points``, ``fields``, ``rotation_order``,
            ``arc_length``, ``state_names``.

        Returns
        -------
        StateLayout
        """
        try:
            return cls(
                n_x=int(d["n_x"]),
                n_points=int(d.get("n_points", 1)),
                fields={str(k): int(v) for k, v in dict(d.get("fields", {})).items()},
                rotation_order=str(d.get("rotation_order", "F")),
                arc_length=tuple(float(v) for v in d.get("arc_length", ())),
                state_names=tuple(str(v) for v in d.get("state_names", ())),
            )
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"not a StateLayout description: {d!r} ({exc})") from exc

    # ------------------------------------------------------------------ access
    @property
    def block_size(self) -> int:
        return self.n_x // self.n_points

    def has(self, name: str) -> bool:
        """Whether the layout has the field ``name``.

        Parameters
        ----------
        name : str
            Field name, e.g. ``"p"`` or ``"R"``.

        Returns
        -------
        bool
        """
        return name in self.fields

    def field_index(self, name: str, point: int | None = None) -> np.ndarray:
        """Indices into ``x`` of field ``name``: shape (n_points, size), or (size,) for one point.

        Parameters
        ----------
        name : str
            Field name; KeyError if the layout has no such field.
        point : int, optional
            One sample point (negative counts from the tip); all points if omitted.

        Returns
        -------
        int array (n_points, size) or (size,)
        """
        if name not in self.fields:
            raise KeyError(f"state layout has no field {name!r}; it has {list(self.fields) or 'none'}")
        start = 0
        for key, size in self.fields.items():
            if key == name:
                break
            start += size
        size = self.fields[name]
        idx = np.arange(self.n_points)[:, None] * self.block_size + start + np.arange(size)[None, :]
        return idx if point is None else idx[point]

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.n_x:
            raise ValueError(f"state has {x.shape[-1]} entries in its last axis, layout expects n_x={self.n_x}")
        return x

    def get(self, x, name: str) -> np.ndarray:
        """Field ``name`` of every point: (..., n_points, size).

        Parameters
        ----------
        x : array (..., n_x)
            States, physical units.
        name : str
            Field name.

        Returns
        -------
        array (..., n_points, size)
        """
        return self._check(x)[..., self.field_index(name)]

    def positions(self, x) -> np.ndarray:
        """Backbone positions, (..., n_points, 3).

        Parameters
        ----------
        x : array (..., n_x)
            States, physical units.

        Returns
        -------
        array (..., n_points, 3)
            Positions (m for the Cosserat layout).
        """
        return self.get(x, "p")

    def rotations(self, x) -> np.ndarray:
        """Rotation matrices of every point, (..., n_points, 3, 3).

        Parameters
        ----------
        x : array (..., n_x)
            States, physical units.

        Returns
        -------
        array (..., n_points, 3, 3)
        """
        flat = self.get(x, "R")
        mats = flat.reshape(flat.shape[:-1] + (3, 3))
        # Column-major storage: flat[3*j + i] = R[i, j], so the reshaped array is R transposed.
        return np.swapaxes(mats, -1, -2) if self.rotation_order == "F" else mats

    def tip_position(self, x) -> np.ndarray:
        """Position of the last point, (..., 3).

        Parameters
        ----------
        x : array (..., n_x)
            States, physical units.

        Returns
        -------
        array (..., 3)
        """
        return self.positions(x)[..., -1, :]

    def tip_rotation(self, x) -> np.ndarray:
        """Rotation matrix of the last point, (..., 3, 3).

        Parameters
        ----------
        x : array (..., n_x)
            States, physical units.

        Returns
        -------
        array (..., 3, 3)
        """
        return self.rotations(x)[..., -1, :, :]

    def pack(self, **values) -> np.ndarray:
        """Assemble states from per-field arrays of shape (..., n_points, size); the inverse of
        :meth:`get`. ``R`` may be given as (..., n_points, 3, 3). Every field must be given."""
        missing = set(self.fields) - set(values)
        if missing:
            raise ValueError(f"pack() is missing fields {sorted(missing)}")
        lead = None
        parts = {}
        for name, size in self.fields.items():
            v = np.asarray(values[name], dtype=float)
            if name == "R" and v.shape[-2:] == (3, 3):
                v = np.swapaxes(v, -1, -2) if self.rotation_order == "F" else v
                v = v.reshape(v.shape[:-2] + (9,))
            if v.shape[-2:] != (self.n_points, size):
                raise ValueError(f"field {name!r}: expected trailing shape {(self.n_points, size)}, got {v.shape}")
            lead = v.shape[:-2] if lead is None else lead
            parts[name] = v
        blocks = np.concatenate([parts[name] for name in self.fields], axis=-1)
        return blocks.reshape(lead + (self.n_x,))
