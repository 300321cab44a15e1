#!/usr/bin/env python3
"""Reference values for `report/src/stats.rs`, computed independently with numpy + scipy.

Run:  python3 -m venv /tmp/statsvenv && /tmp/statsvenv/bin/pip install numpy scipy [rliable]
      /tmp/statsvenv/bin/python campaign/tests/reference_stats.py

Every float is printed with repr() (shortest round-trip form), so pasting it into Rust gives the
same f64 bit for bit. The Rust tests compare against these numbers within 1e-12.

Definitions used (the ones rliable 1.2 uses in rliable/metrics.py):
  IQM          = scipy.stats.trim_mean(scores, 0.25, axis=None): flatten, sort, cut int(0.25 * n)
                 values from each end, mean of the rest.
  mean agg.    = mean over tasks of the per-task mean over runs (rliable aggregate_mean).
  median agg.  = median over tasks of the per-task mean over runs (rliable aggregate_median).
  P(X > Y)     = per task, Mann-Whitney U of x against y divided by N*M (ties count 1/2),
                 averaged over tasks (rliable probability_of_improvement).
  percentile   = numpy.percentile, default 'linear' method.

If rliable is importable the script also checks the point estimates against rliable's own
functions and prints rliable's stratified-bootstrap percentile CIs (numpy's global RNG; 50000 reps,
10000 for P(A>B)). The Rust test compares its own CIs to them loosely: widths and endpoints within
10% of rliable's width, since the random streams differ.

Recorded run (numpy 2.4.6, scipy 1.17.1, rliable 1.2.0 with arch 7.2.0 and pandas 2.3.3 -- arch 7.2
does not import under pandas 3 -- Python 3.11.7; about 5 minutes, nearly all of it in the P(A>B)
bootstrap, which calls scipy's mannwhitneyu per task per resample):
  all rliable point estimates == the scipy/numpy values printed above them (asserted, bit for bit).
  rliable 95% percentile CIs on table A, np.random.seed(s):
                      s = 0                                       s = 1, s = 2 widths
    IQM(A)    50000  [0.3222222222222222, 0.5055555555555555]   0.18333  0.18333
    mean(A)   50000  [0.3333333333333333, 0.9066666666666666]   0.57667  0.57667
    median(A) 50000  [0.31, 0.67]                               0.36000  0.36000
    P(A>B)    10000  [0.43333333333333335, 0.8416666666666667]  0.40833  0.40833
  stats.rs (SplitMix64, reps=50000, seed 0):
    IQM(A)    [0.3222222222222222, 0.5055555555555555]   (seeds 1, 2: the same)
    mean(A)   [0.3333333333333333, 0.9066666666666667]   (seeds 1, 2: widths 0.57667)
    median(A) [0.30999999999999994, 0.6799999999999999] (seeds 1, 2: [0.31, 0.67] up to 1 ulp)
    P(A>B)    [0.44166666666666665, 0.8416666666666667]  (seed 1: [0.43333, 0.84167])
  i.e. widths within 3% of rliable's; the Rust test checks 10% (widths and endpoints).
"""

import numpy as np
import scipy.stats

# 5 runs x 3 tasks: ties within and across tasks, one outlier run (3.0 on task 1).
A = np.array([
    [0.10, 0.50, 0.30],
    [0.20, 0.50, 0.90],
    [0.20, 0.40, 0.35],
    [0.40, 3.00, 0.30],
    [0.15, 0.45, 0.60],
])
# 4 runs x 3 tasks, with values tied to A's, for P(A > B) with unequal run counts.
B = np.array([
    [0.10, 0.45, 0.30],
    [0.25, 0.50, 0.20],
    [0.05, 0.40, 0.35],
    [0.20, 0.60, 0.30],
])
# 1-D samples: the prefixes of length 1..10 cover every int(0.25 * n) case for small n,
# odd and even lengths, ties and a negative outlier.
V = np.array([0.7, -0.2, 1.9, 0.7, 5.5, 0.3, 0.3, 2.2, -4.0, 1.1])


def poi(x, y):
    """P(X > Y) per rliable: scipy's Mann-Whitney U (statistic for x) / (N*M), mean over tasks."""
    per_task = []
    for t in range(x.shape[1]):
        u = scipy.stats.mannwhitneyu(x[:, t], y[:, t], alternative="greater").statistic
        per_task.append(u / (x.shape[0] * y.shape[0]))
    return float(np.mean(per_task)), [float(p) for p in per_task]


def splitmix64(seed, n):
    """First n outputs of SplitMix64 (Steele, Lea, Flood 2014), the Rust module's PRNG."""
    m = (1 << 64) - 1
    out, s = [], seed
    for _ in range(n):
        s = (s + 0x9E3779B97F4A7C15) & m
        z = s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
        out.append(z ^ (z >> 31))
    return out


def main():
    r = repr
    print("# 1-D prefixes of V")
    for n in range(1, len(V) + 1):
        v = V[:n]
        std = r(float(np.std(v, ddof=1))) if n > 1 else "None"
        print(f"n={n} mean={r(float(np.mean(v)))} median={r(float(np.median(v)))} "
              f"iqm={r(float(scipy.stats.trim_mean(v, 0.25)))} std1={std}")
    print("trim_mean(V, 0.1) =", r(float(scipy.stats.trim_mean(V, 0.1))))
    print("trim_mean(V, 0.4) =", r(float(scipy.stats.trim_mean(V, 0.4))))
    qs = [0.0, 2.5, 25.0, 50.0, 97.5, 100.0]
    print("percentile(V, %s) = %s" % (qs, [r(float(p)) for p in np.percentile(V, qs)]))

    for name, m in (("A", A), ("B", B)):
        task_means = m.mean(axis=0)
        print(f"# {name}: iqm={r(float(scipy.stats.trim_mean(m, 0.25, axis=None)))} "
              f"mean_agg={r(float(np.mean(task_means)))} "
              f"median_agg={r(float(np.median(task_means)))} "
              f"flat_median={r(float(np.median(m)))}")
        for t in range(m.shape[1]):
            c = m[:, t]
            print(f"  task {t}: mean={r(float(np.mean(c)))} median={r(float(np.median(c)))} "
                  f"iqm={r(float(scipy.stats.trim_mean(c, 0.25)))} std1={r(float(np.std(c, ddof=1)))}")
    for label, x, y in (("A>B", A, B), ("B>A", B, A), ("A>A", A, A)):
        p, per_task = poi(x, y)
        print(f"P({label}) = {r(p)} per task {[r(v) for v in per_task]}")
    print("splitmix64(1234567) =", splitmix64(1234567, 5))
    print("splitmix64(0) =", splitmix64(0, 3))

    try:
        from rliable import library as rly, metrics
    except ImportError:
        print("rliable not installed: skipped the rliable cross-checks")
        return
    for name, m in (("A", A), ("B", B)):
        assert metrics.aggregate_iqm(m) == scipy.stats.trim_mean(m, 0.25, axis=None)
        assert metrics.aggregate_mean(m) == np.mean(m.mean(axis=0))
        assert metrics.aggregate_median(m) == np.median(m.mean(axis=0))
    for x, y in ((A, B), (B, A), (A, A)):
        assert metrics.probability_of_improvement(x, y) == poi(x, y)[0]
    print("rliable point estimates (IQM, mean, median, P(X>Y)) agree exactly")
    for seed in (0, 1, 2):
        np.random.seed(seed)  # rliable's StratifiedBootstrap draws from numpy's global RNG
        for label, data, fn in (
            ("IQM(A)", {"A": A}, lambda s: np.array([metrics.aggregate_iqm(s)])),
            ("mean(A)", {"A": A}, lambda s: np.array([metrics.aggregate_mean(s)])),
            ("median(A)", {"A": A}, lambda s: np.array([metrics.aggregate_median(s)])),
            ("P(A>B)", {"AB": [A, B]}, lambda x, y: np.array([metrics.probability_of_improvement(x, y)])),
        ):
            # P(A>B) calls scipy's mannwhitneyu per task per resample: 10000 reps keep it ~1 min.
            reps = 10000 if label.startswith("P(") else 50000
            point, ci = rly.get_interval_estimates(data, fn, reps=reps)
            (key,) = point
            lo, hi = float(ci[key][0][0]), float(ci[key][1][0])
            print(f"rliable seed={seed} {label}: point={r(float(point[key][0]))} "
                  f"reps={reps} ci=[{r(lo)}, {r(hi)}] width={r(hi - lo)}")


if __name__ == "__main__":
    main()
