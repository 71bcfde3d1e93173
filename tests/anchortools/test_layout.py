import numpy as np
import pytest

from anchortools import StateLayout


def test_cosserat_layout_indices_and_storage_order():
    layout = StateLayout.cosserat(6, 0.4)
    assert layout.n_x == 144 and layout.block_size == 24
    assert layout.field_index("p", 0).tolist() == [0, 1, 2]
    assert layout.field_index("R", 5).tolist() == list(range(123, 132))
    assert layout.field_index("omega", 5).tolist() == [141, 142, 143]
    assert layout.arc_length == pytest.approx((0.0, 0.08, 0.16, 0.24, 0.32, 0.4))

    rng = np.random.default_rng(0)
    R = np.linalg.qr(rng.normal(size=(6, 3, 3)))[0]
    p = rng.normal(size=(6, 3))
    fields = {name: rng.normal(size=(6, 3)) for name in ("n", "m", "q", "omega")}
    x = layout.pack(p=p, R=R, **fields)
    # column-major: the first three stored numbers of R are its first column
    assert np.array_equal(x[3:6], R[0][:, 0])
    assert np.array_equal(layout.rotations(x), R)
    assert np.array_equal(layout.positions(x), p)
    assert np.array_equal(layout.tip_position(x), p[-1])
    assert np.array_equal(layout.tip_rotation(x[None, None]), R[-1][None, None])


def test_layout_round_trip_and_errors():
    layout = StateLayout.cosserat(3, 1.0)
    assert StateLayout.from_dict(layout.to_dict()) == layout
    with pytest.raises(ValueError, match="multiple"):
        StateLayout(n_x=10, n_points=3)
    with pytest.raises(ValueError, match="sum"):
        StateLayout(n_x=6, n_points=1, fields={"p": 3})
    with pytest.raises(KeyError, match="no field 'p'"):
        StateLayout.flat(2).positions(np.zeros(2))
    with pytest.raises(ValueError, match="n_x=72"):
        layout.positions(np.zeros(144))
    with pytest.raises(ValueError, match="not a StateLayout"):
        StateLayout.from_dict({"fields": {}})
