"""Never a false success (issue 4): the degenerate generators of tests/test_resection*.py over
many seeds. Prints, per generator, how many cases were solved (within 6 sigma), refused (by
reason) and wrong (must be 0). Usage: bench_resection_suite.py [N] (default 200)."""
import sys, collections
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tests'))
import numpy as np
import test_resection as T
import test_resection_prior as P
from photopose import resect, Pose
from photopose.io import TargetField

def tally(name, gen, n):
    c = collections.Counter(); wrong = 0
    for seed in range(n):
        r, truth = gen(seed)
        try:
            ok = T.assert_honest(r, truth)
            c['solved' if ok else 'refused: ' + r.reason.split(':')[0][:30]] += 1
        except AssertionError as e:
            wrong += 1; print('WRONG', name, seed, e)
    print(f"{name}: {n} cases, wrong poses {wrong}, {dict(c)}")

def thirty(seed):
    s = T.make_scene(seed, noise_px=0.03); rng = np.random.default_rng(seed); ids = s.ids.copy()
    w = rng.choice(len(ids), int(round(0.3 * len(ids))), replace=False); ids[w] = np.roll(ids[w], 1)
    return resect(ids, s.xy, s.camera, s.field), s.W_from_P
def fronto(seed):
    s = T.make_scene(seed, distance=[800.0, 2000.0][seed % 2], relief_mm=0.0, tilt_deg=0.0, noise_px=0.05)
    return resect(s.ids, s.xy, s.camera, s.field), s.W_from_P
def mixed(seed):
    rng = np.random.default_rng(1000 + seed)
    s = T.make_scene(seed, distance=rng.uniform(700, 2200), noise_px=rng.uniform(0.0, 0.3), n=int(rng.integers(8, 80)),
                     relief_mm=rng.choice([0.0, 30.0, 200.0]), tilt_deg=rng.uniform(0, 25))
    ids, xy = s.ids.copy(), s.xy.copy(); k = len(ids)
    bad = rng.random(k) < rng.uniform(0, 0.45); xy[bad] += rng.normal(0, 200, (bad.sum(), 2))
    if k > 2 and rng.random() < 0.3: ids[1] = ids[0]
    return resect(ids, xy, s.camera, s.field), s.W_from_P
def wrong_field(seed):
    s = T.make_scene(seed, noise_px=0.02); other = T.make_scene(seed + 100)
    return resect(s.ids, s.xy, s.camera, other.field), s.W_from_P
def behind(seed):
    s = T.make_scene(seed, noise_px=0.02, relief_mm=300)
    m = TargetField(s.field.ids, 2 * s.W_from_P.t - s.field.xyz)
    return resect(s.ids, s.xy, s.camera, m, prior=s.W_from_P if seed % 2 else None), s.W_from_P
def wrong_prior(seed):
    rng = np.random.default_rng(1000 + seed)
    s, ids = P.few_codes(seed, n_codes=int(rng.integers(3, 6)))
    dt = rng.uniform(20, 300); dang = rng.uniform(1, 30)
    prior = P.nudge(s.W_from_P, rng.normal(size=3) * dt / np.sqrt(3), np.radians(rng.normal(size=3) * dang / np.sqrt(3)))
    return resect(ids, s.xy, s.camera, s.field, prior=prior), s.W_from_P
def mixed_prior(seed):
    # mixed corruptions plus few codes and a prior that is good or bad
    rng = np.random.default_rng(5000 + seed)
    s, ids = P.few_codes(seed, n_codes=int(rng.integers(3, 8)), noise_px=rng.uniform(0, 0.3))
    xy = s.xy.copy(); bad = rng.random(len(ids)) < rng.uniform(0, 0.3); xy[bad] += rng.normal(0, 50, (bad.sum(), 2))
    dt = rng.choice([1.0, 10.0, 100.0]); dang = rng.choice([0.05, 0.5, 5.0])
    prior = P.nudge(s.W_from_P, rng.normal(size=3) * dt, np.radians(rng.normal(size=3) * dang))
    return resect(ids, xy, s.camera, s.field, prior=prior), s.W_from_P
n = next((int(a) for a in sys.argv[1:] if a.isdigit()), 200)
for name, gen, k in [("30% wrong IDs", thirty, n), ("fronto-parallel 0.8/2 m", fronto, n), ("random mixtures", mixed, int(1.5 * n)),
                     ("wrong field", wrong_field, n // 4), ("field behind", behind, n // 4),
                     ("4 codes + dots, wrong prior", wrong_prior, n), ("few codes + dots, mixed prior/outliers", mixed_prior, n)]:
    tally(name, gen, k)
