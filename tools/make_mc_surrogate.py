"""Compute the Monte Carlo surrogate of the material fit (core/mc_surrogate/g{g}_eta{eta}.npz).

    python tools/make_mc_surrogate.py --g 0.5 --eta 1.44 [--photons 100000]

At every node of core.mcsurrogate's grid (reduced albedo x optical radius in transport mean free
paths) one core.mc sphere run; the file keeps the phi = 0 row, its standard error, photons, seed and
seconds per node. Nodes already in the file with the same settings are kept, so an interrupted run
resumes; the file is rewritten whole after every node. Prints each node's worst relative standard
error (where the row is >= 5 % of its maximum) and seconds.

    python tools/make_mc_surrogate.py --g 0.8 --eta 1.44 --photons 400000 --top-up --part 0/2   # and 1/2
    python tools/make_mc_surrogate.py --g 0.8 --eta 1.44 --photons 400000 --merge PART0 PART1

``--top-up``: the complete file at fewer photons stays the base; every node gets the missing photons
in a run of its own seed (from --seed, the node and the new total, so no photon is drawn twice) and
the two runs are combined as one of the summed photons (each row the photon-weighted mean of the
two, its standard error sqrt(N1^2 SE1^2 + N2^2 SE2^2) / (N1 + N2)). The nodes go into part files
(``NAME.topupN.partKofM.npz``, resumable like any part) and ``--merge`` writes the surrogate file.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from core import mc, mcsurrogate as ms

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--g", type=float, required=True)
    ap.add_argument("--eta", type=float, required=True)
    ap.add_argument("--photons", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--part", default="0/1", metavar="K/N",
                    help="compute only the nodes whose index is K modulo N (run N of these side by side, then --merge)")
    ap.add_argument("--merge", type=Path, nargs="+", default=None, metavar="PART_FILE",
                    help="combine the part files (same settings) into the surrogate file, then stop")
    ap.add_argument("--top-up", action="store_true",
                    help="add photons to the complete surrogate file at fewer photons, up to --photons (part files)")
    args = ap.parse_args(argv)
    k_part, n_part = (int(v) for v in args.part.split("/"))
    path = ms.surrogate_path(args.g, args.eta, args.out)
    want = {"format": ms.FORMAT, "version": mc.VERSION, "g": args.g, "eta": args.eta,
            "one_minus_albedo": list(ms.ONE_MINUS_ALBEDO), "tau": list(ms.TAU), "n_theta": ms.N_THETA,
            "photons": args.photons}
    shape = (len(ms.ONE_MINUS_ALBEDO), len(ms.TAU), ms.N_THETA)
    phi0, phi0_se, done, nodes = np.zeros(shape), np.zeros(shape), np.zeros(shape[:2], bool), {}
    base_photons = 0
    if args.top_up and not args.merge:
        if not path.exists():
            raise SystemExit(f"{path}: --top-up needs the complete surrogate file to add photons to")
        header, arrays = ms.read(path)
        if not all(header.get(k) == v for k, v in want.items() if k != "photons"):
            raise SystemExit(f"{path}: made with other settings (version, grid, g, eta) than this run")
        base_photons = int(header["photons"])
        if not base_photons < args.photons or not arrays["done"].all():
            raise SystemExit(f"{path}: expected a complete file at fewer than {args.photons} photons a node, "
                             f"got {base_photons} ({int(arrays['done'].sum())}/{arrays['done'].size} nodes)")
        phi0, phi0_se, nodes = arrays["phi0"].copy(), arrays["phi0_se"].copy(), dict(header.get("nodes", {}))
        path = path.with_name(f"{path.stem}.topup{args.photons}.part{k_part}of{n_part}.npz")
    elif n_part > 1:
        path = path.with_name(f"{path.stem}.part{k_part}of{n_part}.npz")
    if path.exists():
        header, arrays = ms.read(path)
        if all(header.get(k) == v for k, v in want.items()):
            phi0, phi0_se, done = arrays["phi0"], arrays["phi0_se"], arrays["done"].astype(bool)
            nodes = header.get("nodes", {})
    if args.merge:
        for part in args.merge:
            header, arrays = ms.read(part)
            if not all(header.get(k) == v for k, v in want.items()):
                raise SystemExit(f"{part}: made with other settings than --g {args.g} --eta {args.eta} --photons {args.photons}")
            new = arrays["done"].astype(bool) & ~done
            phi0[new], phi0_se[new] = arrays["phi0"][new], arrays["phi0_se"][new]
            done |= new
            part_nodes = header.get("nodes", {})
            nodes.update({f"{i}_{j}": part_nodes[f"{i}_{j}"] for i, j in zip(*np.nonzero(new))
                          if f"{i}_{j}" in part_nodes})
        ms.write_atomic(path, {**want, "nodes": nodes}, {"phi0": phi0, "phi0_se": phi0_se, "done": done})
        print(f"{path}: {int(done.sum())}/{done.size} nodes merged")
        return 0
    total = time.perf_counter()
    for i, q in enumerate(ms.ONE_MINUS_ALBEDO):
        for j, tau in enumerate(ms.TAU):
            if done[i, j] or (i * len(ms.TAU) + j) % n_part != k_part:
                continue
            albedo, radius = ms.medium_node(q, tau, args.g)
            key = [args.seed, i, j] + ([args.photons] if base_photons else [])
            seed = int(np.random.SeedSequence(key).generate_state(1)[0])
            n_run = args.photons - base_photons
            t0 = time.perf_counter()
            tab = mc.simulate_sphere(albedo=albedo, g=args.g, eta=args.eta, optical_radius=radius,
                                     n_photons=n_run, seed=seed, n_theta=ms.N_THETA, n_u=2, n_psi=1)
            dt = time.perf_counter() - t0
            row, row_se = tab.phi0, tab.phi0_se
            before = nodes.get(f"{i}_{j}", {})
            if base_photons:
                # two runs of one estimator: the photon-weighted mean, and its standard error
                n1, n2 = base_photons, n_run
                row = (n1 * phi0[i, j] + n2 * tab.phi0) / (n1 + n2)
                row_se = np.sqrt((n1 * phi0_se[i, j]) ** 2 + (n2 * tab.phi0_se) ** 2) / (n1 + n2)
            phi0[i, j], phi0_se[i, j], done[i, j] = row, row_se, True
            strong = row >= 0.05 * row.max()
            rel = float(np.max(row_se[strong] / row[strong]))
            record = {"seed": seed, "seconds": round(dt, 2), "rel_se_max": rel, "balance": tab.energy.balance}
            if base_photons:
                runs = before.get("runs", [{k: before.get(k) for k in ("seed", "seconds", "balance")}
                                           | {"photons": base_photons}])
                record = {**record, "seconds": round(dt + sum(r.get("seconds") or 0.0 for r in runs), 2),
                          "runs": runs + [{"seed": seed, "seconds": round(dt, 2), "balance": tab.energy.balance,
                                           "photons": n_run}]}
            nodes[f"{i}_{j}"] = record
            ms.write_atomic(path, {**want, "nodes": nodes}, {"phi0": phi0, "phi0_se": phi0_se, "done": done})
            print(f"1-a' {q:g} tau' {tau:g}: rel. SE <= {100 * rel:.1f} %, {dt:.1f} s", flush=True)
    print(f"{path}: {int(done.sum())}/{done.size} nodes, {time.perf_counter() - total:.0f} s this run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
