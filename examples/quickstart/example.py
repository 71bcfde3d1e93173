# %% [markdown]
# # Quickstart: fit an equilibrium-anchored HYBRID predictor and check its stability
#
# Uses the built-in synthetic arm (same 144-dimensional state layout as the Cosserat-rod arm), so
# it runs in seconds. Replace `make_synthetic_dataset` by `anchortools.load_dataset(DIR)` for a
# data set made with `anchortools generate` (or the paper authors' files).

# %%
import numpy as np

import anchortools as at
from anchortools.studies.synthetic import make_synthetic_dataset


def main(quick: bool = False) -> dict:
    n_steps = 60 if quick else 200
    equilibria, train, test = make_synthetic_dataset(n_equilibria=400, n_train=12, n_test=6, n_steps=n_steps)

    # %% fit the anchor on D2 and the residual on D1; roll out on the OOD test inputs
    hybrid = at.make_predictor("hybrid", beta=0.5, residual__alpha=1.0, clip_x=8.0, clip_u=8.0)
    hybrid.fit(train, equilibria)
    x_pred = hybrid.rollout(test.x[:, 0], test.u[:, :-1])  # (6, T, 144), physical units
    scores = hybrid.score(test)  # Table I metrics of the same rollouts
    print({k: round(v, 3) for k, v in scores.items()})

    # %% the Prop. 1 certificate; enforce_stability=True makes condition (11) hold by construction
    print("plain:", hybrid.certificate().to_dict())
    stable = at.make_predictor("hybrid", beta=0.5, enforce_stability=True, clip_x=8.0, clip_u=8.0)
    certificate = stable.fit(train, equilibria).certificate()
    print("enforced:", certificate.to_dict())

    # %% save and load (a pickle-free .npz)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        at.save_predictor(hybrid, Path(tmp) / "hybrid.npz")
        again = at.load_predictor(Path(tmp) / "hybrid.npz")
        assert np.array_equal(again.rollout(test.x[:, 0], test.u[:, :-1]), x_pred)

    assert scores["completion_rate"] == 1.0 and certificate.condition_holds
    return scores


if __name__ == "__main__":
    main()
