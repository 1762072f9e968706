"""Record and compare the bench loop's QP data, plans and QP iterations of two builds (up to rounding).

usage: PYTHONPATH=<build A's python> python tools/prepare_compare.py dump A.npz
       PYTHONPATH=<build B's python> python tools/prepare_compare.py dump B.npz
       python tools/prepare_compare.py compare A.npz B.npz
(`rti_timings`, both vehicles, perception on and off, 150 cycles each, every cycle recorded.)"""

import sys

import numpy as np

NAMES = ("A", "B", "b", "Q", "R", "q", "r", "C", "lg", "ug", "lbx", "ubx", "zl", "Zl")


def dump(path: str) -> None:
    from pcnmpc.bench.controller import rti_timings

    out = {}
    for plat in ("quadrotor", "hexarotor_tilted"):
        for perc in (True, False):
            rec: dict[str, list] = {"qp": [], "x": [], "u": [], "it": []}

            def on_step(i, ctl, rec=rec):
                qp = ctl.core.qp_copy()
                arrays = [np.ravel(np.array(m)) for n in NAMES for m in getattr(qp, n)]
                rec["qp"].append(np.concatenate(arrays))
                rec["x"].append(ctl.predicted_states().ravel())
                rec["u"].append(ctl.predicted_inputs().ravel())
                rec["it"].append(ctl.stats.qp_iterations)

            rti_timings(plat, 25, 10, perc, 100, warmup=50, on_step=on_step)
            key = f"{plat}_{'on' if perc else 'off'}"
            for k, v in rec.items():
                out[f"{key}_{k}"] = np.array(v)
    np.savez(path, **out)


def compare(pa: str, pb: str) -> None:
    with np.load(pa) as za, np.load(pb) as zb:
        a, b = dict(za), dict(zb)
    for key in sorted({k.rsplit("_", 1)[0] for k in a}):
        line = [key]
        for f in ("qp", "x", "u"):
            A, B = a[f"{key}_{f}"], b[f"{key}_{f}"]
            fin = np.isfinite(A)
            assert np.array_equal(fin, np.isfinite(B)), "non-finite entries differ"
            d = np.abs(np.where(fin, A, 0.0) - np.where(fin, B, 0.0))
            scale = np.maximum(1.0, np.abs(np.where(fin, A, 0.0)).max(axis=1, keepdims=True))
            rel = (d / scale).max(axis=1)
            line.append(f"{f}: max rel {rel.max():.1e} (cycle {rel.argmax()})")
        ia, ib = a[f"{key}_it"], b[f"{key}_it"]
        line.append(f"same QP iterations {np.sum(ia == ib)}/{len(ia)}")
        print("; ".join(line))


if __name__ == "__main__":
    if sys.argv[1] == "dump":
        dump(sys.argv[2])
    else:
        compare(sys.argv[2], sys.argv[3])
