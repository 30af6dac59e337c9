"""The model of docs/scaling.md, fitted to scripts/scaling.py's records: the wall seconds of a
step on the slowest of P ranks with N particles,

    T(N, P) = lambda * sum_s t_s(N / P)                          (compute)
            + M(N, P) * alpha + B(N, P) / beta                   (point to point)
            + R(N) * alpha_r * ceil(log2 P)                      (collectives)
            + s * c * sqrt(N / P)                                (the peers' candidates)

t_s(n): the wall seconds of stage s (the loop's untimed rest one more) for n particles on one
rank, interpolated in log n between the one-rank runs' seconds per particle, held at the end
runs' value beyond them (the pressure's iterations' growth over the runs' sizes included); lambda: the busiest rank's fluid
over the mean (the stages' work is the fluid's); M: the point-to-point messages a rank sends in a
step, m0 + m1 log2 P fitted to the monitored runs (Open MPI's count: ours, PETSc's and hypre's),
scaled by the pressure iterations; B = b_g * g, g = kappa sqrt(N / P) the ghosts of the busiest
rank, b_g the bytes it sends per ghost; R: the collective operations per step (monitored); k N the
management candidates a step (all ranks'), s the seconds of the choice per candidate
(scaling.py --choose): each rank decides its own (in its compute) with those its peers send, the
ones near its box, c sqrt(N / P) a step on the busiest rank (c fitted like kappa).
alpha, beta, alpha_r: this machine's measured latency and bandwidth for the check against its
own 2-rank runs, a cluster's (assumed: CLUSTER) for the predictions."""
import math

import numpy as np

CLUSTER = dict(alpha=2e-6, beta=10e9, alpha_r=2e-6)  # InfiniBand-class network (assumed)
PREDICT_N = (1e6, 1e7, 1e8)
PREDICT_P = (64, 1024)


def _busiest(record, key):
    return max(r[key] for r in record["per_rank"])


def _iterations(record):
    its = record["pressure_iterations"]
    return sum(its) / len(its)


def _power_fit(n, y):
    """(a, e) of y = a n^e, least squares in logs; e = 0 from a single point."""
    n, y = np.asarray(n, float), np.maximum(np.asarray(y, float), 1e-30)
    if len(set(n)) < 2:
        return float(np.exp(np.mean(np.log(y)))), 0.0
    e, log_a = np.polyfit(np.log(n), np.log(y), 1)
    return float(np.exp(log_a)), float(e)


def _per_particle(ones):
    """stage -> (sizes, wall seconds per particle) of the one-rank runs, with "(untimed)" the
    loop's seconds outside the stages."""
    n = np.array([r["particles"] for r in ones], dtype=float)
    stages = sorted(set().union(*(r["per_rank"][0]["wall_s"] for r in ones)))
    table = {s: np.array([r["per_rank"][0]["wall_s"].get(s, 0.0) for r in ones]) / n
             for s in stages}
    table["(untimed)"] = np.array([max(r["per_rank"][0]["step_wall_s"]
                                       - sum(r["per_rank"][0]["wall_s"].values()), 0.0)
                                   for r in ones]) / n
    return n, table


class Model:
    """The fit of the model to the records (one-rank runs for c_s and the iterations, monitored
    runs for M, B, R and lambda)."""

    def __init__(self, records):
        choices = [pair for r in records for pair in r.get("choose", [])]
        records = [r for r in records if "ranks" in r]
        ones = list({r["particles"]: r for r in sorted(
            (r for r in records if r["ranks"] == 1 and not r.get("monitored")),
            key=lambda r: r["particles"], reverse=True)}.values())[::-1]  # the newest run per N
        monitored = [r for r in records if r.get("monitored") and r["ranks"] > 1]
        if not ones or not monitored:
            raise SystemExit("the model needs one-rank runs and monitored runs on several ranks")
        n = [r["particles"] for r in ones]
        self.sizes, self.compute = _per_particle(ones)
        self.iterations = _power_fit(n, [_iterations(r) for r in ones])
        self.monitored = monitored
        reference = max(r["particles"] for r in monitored)
        at_reference = sorted((r for r in monitored if r["particles"] == reference),
                              key=lambda r: r["ranks"])
        self.reference_n = reference
        self.reference_iterations = np.mean([_iterations(r) for r in at_reference])
        logp = [math.log2(r["ranks"]) for r in at_reference]
        messages = [max(m[0] for m in r["monitored"]) for r in at_reference]
        self.messages = np.polyfit(logp, messages, 1)[::-1] if len(set(logp)) > 1 \
            else np.array([messages[0], 0.0])
        widest = at_reference[-1]
        ghosts = [_busiest(r, "ghosts") for r in at_reference]
        self.kappa = max(g / math.sqrt(r["particles"] / r["ranks"])
                         for g, r in zip(ghosts, at_reference))
        self.bytes_per_ghost = max(m[1] / max(q["ghosts"], 1)
                                   for m, q in zip(widest["monitored"], widest["per_rank"]))
        self.collectives = max(max(m[2] for m in r["monitored"]) for r in at_reference)
        self.imbalance = max(_busiest(r, "fluid") / np.mean([q["fluid"] for q in r["per_rank"]])
                             for r in at_reference)
        self.widest_ranks = widest["ranks"]
        k, t = np.array(choices, dtype=float).reshape(-1, 2).T
        self.choice_seconds = float(k @ t / (k @ k)) if len(k) else 0.0  # per candidate
        counted = sorted((r for r in records if "management_candidates_per_step" in r),
                         key=lambda r: r["particles"])
        self.candidates = (counted[-1]["management_candidates_per_step"]
                           / counted[-1]["particles"]) if counted else 0.0
        self.peer_candidates = max((_busiest(r, "peer_candidates")
                                    / math.sqrt(r["particles"] / r["ranks"])
                                    for r in at_reference if "peer_candidates" in r["per_rank"][0]),
                                   default=0.0)

    def stage_seconds(self, n):
        """stage -> one core's wall seconds for a step of n particles (t_s(n))."""
        logn = np.log(np.clip(n, self.sizes.min(), self.sizes.max()))
        return {s: float(np.interp(logn, np.log(self.sizes), c)) * n
                for s, c in self.compute.items()}

    def terms(self, n, p, machine, imbalance=None):
        """Seconds of a step on the slowest of p ranks: compute, messages, bytes, collectives."""
        a, e = self.iterations
        its = a * n ** e / self.reference_iterations  # iterations relative to the fit's runs
        lam = (self.imbalance if imbalance is None else imbalance) if p > 1 else 1.0
        compute = lam * sum(self.stage_seconds(n / p).values())
        peers = self.choice_seconds * self.peer_candidates * math.sqrt(n / p)
        if p == 1:
            return dict(compute=compute, messages=0.0, bytes=0.0, collectives=0.0, peers=0.0)
        messages = (self.messages[0] + self.messages[1] * math.log2(p)) * its
        ghosts = self.kappa * math.sqrt(n / p)
        return dict(compute=compute, messages=messages * machine["alpha"],
                    bytes=self.bytes_per_ghost * ghosts / machine["beta"],
                    collectives=self.collectives * its * machine["alpha_r"]
                    * math.ceil(math.log2(p)), peers=peers)


def _measured_two_ranks(records):
    return sorted((r for r in records if r["ranks"] == 2 and not r.get("monitored")),
                  key=lambda r: r["particles"])


def report(records):
    """docs/scaling.md's tables from the records (markdown)."""
    model = Model(records)
    records = [r for r in records if "ranks" in r]
    lines = ["# Scaling model (scripts/scaling.py --model)", ""] + _measured(records) + [
             "## Compute per stage (one rank): wall us per particle per step", "",
             "| stage | " + " | ".join(f"N = {n:.0f}" for n in model.sizes) + " |",
             "| --- |" + " --- |" * len(model.sizes)]
    for stage, c in sorted(model.compute.items(), key=lambda kv: -kv[1][-1]):
        lines.append(f"| {stage} | " + " | ".join(f"{1e6 * v:.2f}" for v in c) + " |")
    total = sum(model.compute.values())
    lines.append("| **step** | " + " | ".join(f"**{1e6 * v:.2f}**" for v in total) + " |")
    a, e = model.iterations
    lines += ["", f"Pressure iterations per step: {a:.3g} N^{e:+.3f} "
              f"({a * 1e6 ** e:.1f} at 1e6, {a * 1e8 ** e:.1f} at 1e8).", "",
              "## Communication (monitored runs: every MPI message, hypre's included)", "",
              "| N | ranks | messages/step (busiest) | bytes/step (busiest) | collectives/step | "
              "ghosts (busiest) | fluid max/mean | pressure its |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(model.monitored, key=lambda r: (r["particles"], r["ranks"])):
        m = r["monitored"]
        lines.append(f"| {r['particles']} | {r['ranks']} | {max(x[0] for x in m):.0f} | "
                     f"{max(x[1] for x in m):.0f} | {max(x[2] for x in m):.0f} | "
                     f"{_busiest(r, 'ghosts')} | "
                     f"{_busiest(r, 'fluid') / np.mean([q['fluid'] for q in r['per_rank']]):.3f}"
                     f" | {_iterations(r):.1f} |")
    lines += ["", f"Fit at N = {model.reference_n}: messages per step M = "
              f"{model.messages[0]:.0f} + {model.messages[1]:.0f} log2 P; ghosts of the busiest "
              f"rank g = {model.kappa:.2f} sqrt(N/P); {model.bytes_per_ghost:.0f} bytes sent per "
              f"ghost per step; R = {model.collectives:.0f} collectives per step; "
              f"lambda = {model.imbalance:.3f} (at up to {model.widest_ranks} ranks); management: "
              f"{model.candidates:.2e} candidates per particle a step, "
              f"{1e6 * model.choice_seconds:.1f} us a candidate to choose, the busiest rank "
              f"given {model.peer_candidates:.3f} sqrt(N/P) of its peers' a step.", ""]
    lines += _check(model, records) + [""] + _predictions(model)
    return "\n".join(lines) + "\n"


def _measured(records):
    """The timed runs: a step on 1 and 2 ranks, per stage at the largest N, and per stage what a
    rank asked of MPI (2 ranks, the largest N)."""
    timed = sorted((r for r in records if not r.get("monitored")),
                   key=lambda r: (r["particles"], r["ranks"]))
    if not timed:
        return []
    lines = ["## Measured", "", "| N | ranks | s/step (slowest rank) | speed-up | set-up s | "
             "peak RSS KiB/particle (all ranks) | pressure iterations |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    one = {}
    for r in timed:
        wall = max(q["step_wall_s"] for q in r["per_rank"])
        one.setdefault(r["particles"], wall if r["ranks"] == 1 else None)
        speedup = f"{one[r['particles']] / wall:.2f}" if one[r["particles"]] and r["ranks"] > 1 \
            else "-"
        rss = sum(q["peak_rss_bytes"] for q in r["per_rank"]) / r["particles"] / 1024
        lines.append(f"| {r['particles']} | {r['ranks']} | {wall:.3f} | {speedup} | "
                     f"{r['setup_wall_s']:.1f} | {rss:.2f} | {r['pressure_iterations']} |")
    largest = max(r["particles"] for r in timed)
    pair = {r["ranks"]: r for r in timed if r["particles"] == largest}
    if 1 in pair and 2 in pair:
        lines += ["", f"Per stage at N = {largest} (wall s per step; 2 ranks: the slowest rank):",
                  "", "| stage | 1 rank | 2 ranks | speed-up |", "| --- | --- | --- | --- |"]
        first = pair[1]["per_rank"][0]["wall_s"]
        for stage in sorted(first, key=first.get, reverse=True):
            two = max(q["wall_s"].get(stage, 0.0) for q in pair[2]["per_rank"])
            lines.append(f"| {stage} | {first[stage]:.4f} | {two:.4f} | "
                         f"{first[stage] / max(two, 1e-12):.2f} |")
        lines += ["", "What rank 0 asked of MPI per step at 2 ranks (mpi4py: collectives, "
                  "point-to-point messages sent, bytes sent; PETSc's log: messages sent and "
                  "received, their bytes, reductions):", "",
                  "| stage | mpi4py collectives | mpi4py messages | mpi4py bytes | PETSc messages "
                  "| PETSc bytes | PETSc reductions |", "| --- | --- | --- | --- | --- | --- | --- |"]
        rank0 = pair[2]["per_rank"][0]
        for stage in sorted(rank0["mpi4py"]):
            a, b = rank0["mpi4py"][stage], rank0["petsc"].get(stage, {})
            if any(a.values()) or any(b.values()):
                lines.append(f"| {stage} | {a['collectives']:.1f} | {a['messages']:.1f} | "
                             f"{a['bytes']:.0f} | {b.get('messages', 0):.1f} | "
                             f"{b.get('bytes', 0):.0f} | {b.get('reductions', 0):.1f} |")
        totals = [sum(rank0["mpi4py"][k][c] for k in rank0["mpi4py"])
                  for c in ("collectives", "messages", "bytes")]
        petsc = [sum(rank0["petsc"][k][c] for k in rank0["petsc"])
                 for c in ("messages", "bytes", "reductions")]
        lines.append(f"| **step** | **{totals[0]:.1f}** | **{totals[1]:.1f}** | **{totals[2]:.0f}**"
                     f" | **{petsc[0]:.1f}** | **{petsc[1]:.0f}** | **{petsc[2]:.1f}** |")
    return lines + [""]


def _check(model, records):
    lines = ["## Check: the model against this machine's 2-rank runs", "",
             "| N | measured s/step (slowest rank) | model s/step | model: compute, messages, "
             "bytes, collectives, peers' candidates | measured 1 -> 2 speed-up | model |",
             "| --- | --- | --- | --- | --- | --- |"]
    ones = {r["particles"]: r for r in records if r["ranks"] == 1}
    for r in _measured_two_ranks(records):
        machine = dict(alpha=r["allreduce_latency_s"], beta=r["bandwidth_bytes_s"],
                       alpha_r=r["allreduce_latency_s"])
        lam = _busiest(r, "fluid") / np.mean([q["fluid"] for q in r["per_rank"]])
        t = model.terms(r["particles"], 2, machine, imbalance=lam)
        one = ones.get(r["particles"])
        measured = max(q["step_wall_s"] for q in r["per_rank"])
        speedup = f"{one['per_rank'][0]['step_wall_s'] / measured:.2f}" if one else "-"
        predicted = sum(model.terms(r["particles"], 1, machine).values()) / sum(t.values())
        lines.append(f"| {r['particles']} | {measured:.3f} | {sum(t.values()):.3f} | "
                     + ", ".join(f"{v:.3f}" for v in t.values())
                     + f" | {speedup} | {predicted:.2f} |")
    return lines


def _predictions(model):
    lines = ["## Predictions on a cluster (alpha = "
             f"{CLUSTER['alpha'] * 1e6:.0f} us, beta = {CLUSTER['beta'] / 1e9:.0f} GB/s, "
             f"alpha_r = {CLUSTER['alpha_r'] * 1e6:.0f} us per level; assumed)", "",
             "| N | ranks | particles/rank | s/step | compute | messages | bytes | collectives | "
             "peers' candidates | efficiency | limited by |",
             "| --- | --- | --- | --- | --- | --- | --- | "
             "--- | --- | --- | --- |"]
    for n in PREDICT_N:
        alone = sum(model.terms(n, 1, CLUSTER).values())
        for p in PREDICT_P:
            t = model.terms(n, p, CLUSTER)
            total = sum(t.values())
            comm = {k: v for k, v in t.items() if k != "compute"}
            limit = max(comm, key=comm.get)
            lines.append(f"| {n:.0e} | {p} | {n / p:.3g} | {total:.3f} | "
                         + " | ".join(f"{v:.4f}" for v in t.values())
                         + f" | {alone / (p * total):.2f} | {limit} |")
    return lines
