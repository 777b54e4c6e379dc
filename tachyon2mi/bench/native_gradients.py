"""Gradients of the native engine against central finite differences.

``python -m tachyon2mi.bench.native_gradients [--res 32 24] [--spp 64] [--fd-spp 256]
[--seeds 4] [--boundary 0.25] [--sppp N] [--sppi N] [--sampler ldsampler] [--h H] [--ad-over-step]
[--lights point ...] [--kinds ...] [--integrators ...]
[--without ...] [--light-radius R] [--md docs/native_gradients.md] [--table-from LOG,...]``
measures, for each parameter kind (:data:`KINDS`), light kind
(:data:`.gradient_scene.LIGHTS`) and integrator (``direct_projective``,
``prb_projective``), the derivative of a weighted image loss L = Σ w·I
(:func:`.gradient_scene.ramp_weights`) with respect to a scalar step t along a fixed
direction, by AD and by central differences.

Variance reduction: AD renders take ``--spp`` samples for the interior term (the
integrator's ``sppc``) and ``--boundary`` times as many for the visibility terms
(``sppp``, ``sppi``; ``--sppp``/``--sppi`` set them directly); ``--sampler`` picks the
sensor's Mitsuba sampler for both estimates (``ldsampler``: randomised low-discrepancy
points, unbiased, a new scramble per seed); the differences use common random numbers (the
same seed on both sides of the step) at ``--fd-spp``, with the kind's step h or ``--h``;
``--ad-over-step`` takes each seed's AD at a stratified uniform point of [−h, h] instead of
at 0, so that both estimate the same secant. Each estimate is averaged over ``--seeds`` seeds; the
table gives both means, their seed-to-seed spreads (standard error of the mean / |mean|)
and |AD − FD| / |FD|. ``camera centre`` takes AD through :class:`..native.world_shift.WorldShift`
(the world moves by −t) and differences through ``camera.center`` itself.

The scene is :mod:`.gradient_scene` built with ``gradients=True``, so every light is a
small area emitter (or the constant environment of SKY_LIGHT) and casts a shadow edge the
integrators see. ``--md`` writes the table between the ``native-gradients-table``
markers of that file (the whole file when it has none), with the command line and CPU;
``--table-from`` makes it from earlier runs' printed lines instead (a ``.md`` source: the
rows and command of its table), a later source's row replacing an earlier source's row of
the same light, parameter, integrator and AD point.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from . import gradient_scene as GS

LIGHTS = GS.LIGHTS

# kind -> (key, direction of the step, finite-difference step h)
KINDS = {
    "sphere centre": ("sphere.0.center", (1.0, 0.0, 0.0), 0.1),
    "sphere radius": ("sphere.0.radius", None, 0.05),
    "mesh vertices": ("mesh.0.vertex_positions", (1.0, 0.0, 0.0), 0.1),
    "light position": ("light.0.position", (1.0, 0.0, 0.0), 0.2),
    "camera centre": ("camera.center", (1.0, 0.0, 0.0), 0.05),
}
MARK = ("<!-- native-gradients-table -->", "<!-- /native-gradients-table -->")


def _setter(ts, key, direction):
    """f(t) -> the value of ``key`` at step t."""
    import mitsuba as mi
    base = ts.params[key]
    if key.endswith("vertex_positions"):
        b = np.array(base, np.float64).reshape(-1, 3)
        e = np.tile(np.asarray(direction, np.float64), (len(b), 1)).ravel()
        b0 = mi.Float(b.ravel().astype(np.float32))
        return lambda t: b0 + t * mi.Float(e.astype(np.float32))
    if direction is None:
        v0 = float(np.array(base).ravel()[0])
        return lambda t: mi.Float(v0) + t
    v0 = np.array(base, np.float64).ravel()
    cls = type(base)
    return lambda t: cls(*[float(v0[k]) + t * float(direction[k]) for k in range(3)])


# the integrator that estimates the same image for the differences (primal only)
PRIMAL = {"direct_projective": "direct", "prb_projective": "path"}


def integrator_dict(name: str, spp: int, boundary: float, guiding: str = "octree", sppp=None, sppi=None) -> dict:
    """The projective integrator with ``spp`` interior and ``boundary``·spp visibility
    samples a pixel (they count only when ``mi.render`` gets spp=0, :func:`render_ad`).
    Guiding stays Mitsuba's default ``octree``: ``grid`` is 4× faster here but loses most
    of the shadow's boundary term (sphere radius: −1.7 against −34 by ``octree``, one
    seed at 24×18, 64 spp; the differences give −59 at 32×24), and ``none`` has ~10×
    the spread. ``sppp``/``sppi``: the visibility samples instead of ``boundary``·spp."""
    n = max(1, int(round(spp * boundary)))
    return {"type": name, "max_depth": 3, "sppc": int(spp), "sppp": int(n if sppp is None else sppp),
            "sppi": int(n if sppi is None else sppi), "guiding": guiding}


def render_ad(ts, integ: dict, seed: int):
    """Render through the projective integrator with its own sppc/sppp/sppi."""
    import mitsuba as mi
    return ts._compose(mi.render(ts.scene, ts.params.render_params(), integrator=ts.integrator(integ),
                                 spp=0, seed=seed))


def product_loss(img, img2, target):
    """mean((I1 - T)(I2 - T)) for two independent renders I1 (differentiated), I2 (detached).

    Its expectation is the noise-free squared error, with no variance term, and the
    gradient it back-propagates, 2 mean((I2 - T) dI1), has the noise-free loss's gradient
    as its expectation: the factors are independent, so E[(I2 - T) dI1] = (E I2 - T) E dI1.
    The mean squared error of one render instead adds the gradient of the pixel variance,
    which moves its minimum. Returns the loss estimate (after back-propagating)."""
    import drjit as dr
    r2 = img2 - target
    dr.backward(2.0 * dr.mean(r2 * img, axis=None))
    return dr.mean(dr.detach(img - target) * r2, axis=None)


def measure(light: str, kind: str, integrator: str, res=(32, 24), spp=64, seeds=4, fd_spp=None,
            tri_y: float = -1.0, boundary: float = 0.25, h: float = None, guiding: str = "octree",
            without=(), seed0: int = 0, sampler: str = "independent", sppp=None, sppi=None,
            over_step: bool = False):
    """AD and FD of one row (a dict); ``without``: objects of the scene left out,
    ``seed0``: first seed (AD seeds 1000 + seed0 + s, FD seeds 2000 + seed0 + s);
    ``sampler``: the sensor's sampler; ``sppp``/``sppi``: :func:`integrator_dict`;
    ``over_step``: take the AD of seed s at t = h·(2(s + u)/seeds − 1), u uniform, so that its
    mean estimates the same secant as the differences (no O(h) or pixel-scale step bias)."""
    import drjit as dr
    import mitsuba as mi
    key, direction, h0 = KINDS[kind]
    h = h0 if h is None else h
    ts = GS.load(tuple(res), light, tri_y=tri_y, without=without, sampler=sampler)
    w = GS.ramp_weights(res)
    integ = integrator_dict(integrator, spp, boundary, guiding, sppp, sppi)
    plain = {"type": PRIMAL.get(integrator, integrator)}
    if plain["type"] != "direct":
        plain["max_depth"] = 3
    p = ts.params
    f = _setter(ts, key, direction)
    shift = None
    if kind == "camera centre":
        from ..native.world_shift import WorldShift
        shift = WorldShift(ts)

    def loss(seed, n, integ):
        img = render_ad(ts, integ, seed) if n is None else ts.render(spp=n, seed=seed, integrator=integ)
        return dr.sum(img * w, axis=None)

    def at(t):
        p[key] = f(t)
        p.update()

    ad, fd = [], []
    offsets = np.random.default_rng(seed0 + 7).uniform(0.0, 1.0, seeds)
    for s in range(seeds):
        # AD at t = 0, or (over_step) at a stratified uniform point of [-h, h]: the mean of
        # L'(t) over that interval is exactly the central difference (L(h) - L(-h)) / 2h
        t = mi.Float(float(h * (2 * (s + offsets[s]) / seeds - 1)) if over_step else 0.0)
        dr.enable_grad(t)
        if shift is not None:
            shift.apply(mi.Vector3f(t, 0.0, 0.0) * mi.Vector3f(*direction))
        else:
            at(t)
        dr.backward(loss(1000 + seed0 + s, None, integ))
        ad.append(float(dr.grad(t)[0]))
        if shift is not None:
            shift.apply(None)
        with dr.suspend_grad():
            n = fd_spp or spp * 4
            at(mi.Float(h))
            lp = float(np.asarray(loss(2000 + seed0 + s, n, plain)).ravel()[0])
            at(mi.Float(-h))
            lm = float(np.asarray(loss(2000 + seed0 + s, n, plain)).ravel()[0])
        fd.append((lp - lm) / (2 * h))
    at(mi.Float(0.0))
    ad, fd = np.array(ad), np.array(fd)
    return {"light": light, "kind": kind, "integrator": integrator, "ad": float(ad.mean()),
            "fd": float(fd.mean()), "ad_spread": _spread(ad), "fd_spread": _spread(fd),
            "rel_err": float(abs(ad.mean() - fd.mean()) / max(abs(fd.mean()), 1e-30)),
            "spp": int(spp), "boundary": float(boundary), "fd_spp": int(fd_spp or spp * 4), "seeds": int(seeds),
            "sppp": integ["sppp"], "sppi": integ["sppi"], "sampler": sampler, "h": float(h), "over_step": bool(over_step),
            "ad_values": [float(x) for x in ad], "fd_values": [float(x) for x in fd]}


def _spread(a) -> float:
    """Standard error of the mean over |mean| (nan for one seed)."""
    a = np.asarray(a, np.float64)
    if len(a) < 2:
        return float("nan")
    return float(a.std(ddof=1) / np.sqrt(len(a)) / max(abs(a.mean()), 1e-30))


def applicable(light: str, kind: str) -> bool:
    return kind != "light position" or light in GS.POSITIONED


def _line(r) -> str:
    if "error" in r:
        return f"{r['light']:12s} {r['kind']:15s} {r['integrator']:18s} failed: {r['error']}"
    return (f"{r['light']:12s} {r['kind']:15s} {r['integrator']:18s} AD {r['ad']:+.5g} (±{100 * r['ad_spread']:.2f} %) "
            f"FD {r['fd']:+.5g} (±{100 * r['fd_spread']:.2f} %) err {100 * r['rel_err']:.1f} % "
            f"spp {r['spp']}x{r['boundary']:g} fd {r['fd_spp']} seeds {r['seeds']} "
            f"sppp {r['sppp']} sppi {r['sppi']} sampler {r['sampler']} h {r['h']:g}"
            + (" AD over the step" if r.get("over_step") else ""))


def _settings(r) -> str:
    """The table's settings cell: sppc / sppp / sppi / FD spp / seeds (, sampler, h)."""
    n = max(1, int(round(r["spp"] * r["boundary"])))
    cell = f"{r['spp']} / {r.get('sppp', n)} / {r.get('sppi', n)} / {r['fd_spp']} / {r['seeds']}"
    extra = [x for x in (r.get("sampler", "independent") != "independent" and r["sampler"],
                         r.get("h") is not None and f"h {r['h']:g}", r.get("over_step") and "AD over ±h") if x]
    return cell + (", " + ", ".join(extra) if extra else "")


def table(rows, cmd: str, cpu: str) -> str:
    lines = [f"Command: `{cmd}`; CPU: {cpu}.", "",
             "| light | parameter | integrator | AD | FD | AD spread | FD spread | \\|AD−FD\\|/\\|FD\\| | sppc / sppp / sppi / FD spp / seeds |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['light']} | {r['kind']} | `{r['integrator']}` | failed: {r['error']} | | | | | |")
            continue
        lines.append(f"| {r['light']} | {r['kind']} | `{r['integrator']}` | {r['ad']:+.4g} | {r['fd']:+.4g} | "
                     f"{100 * r['ad_spread']:.2f} % | {100 * r['fd_spread']:.2f} % | **{100 * r['rel_err']:.1f} %** | "
                     f"{_settings(r)} |")
    return "\n".join(lines) + "\n"


def write_md(path: str, text: str) -> None:
    """Put ``text`` between the markers of ``path`` (atomically), or make it the file."""
    import os
    import tempfile
    try:
        old = open(path, encoding="utf-8").read()
    except FileNotFoundError:
        old = ""
    if MARK[0] in old and MARK[1] in old:
        head, rest = old.split(MARK[0], 1)
        _, tail = rest.split(MARK[1], 1)
        new = head + MARK[0] + "\n" + text + MARK[1] + tail
    else:
        new = MARK[0] + "\n" + text + MARK[1] + "\n"
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(new)
    os.replace(tmp, path)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.native_gradients")
    ap.add_argument("--res", type=int, nargs=2, default=(32, 24))
    ap.add_argument("--spp", type=int, default=64, help="AD interior samples a pixel (sppc)")
    ap.add_argument("--boundary", type=float, default=0.25, help="visibility samples (sppp, sppi) = this × --spp")
    ap.add_argument("--sppp", type=int, default=None, help="primary visibility samples (default: --boundary × --spp)")
    ap.add_argument("--sppi", type=int, default=None, help="indirect visibility samples (default: --boundary × --spp)")
    ap.add_argument("--guiding", default="octree", choices=("octree", "grid", "none"))
    ap.add_argument("--sampler", default="independent", choices=("independent", "ldsampler", "stratified", "multijitter"),
                    help="the sensor's Mitsuba sampler (both estimates)")
    ap.add_argument("--h", type=float, default=None, help="finite-difference step (default: the kind's, KINDS)")
    ap.add_argument("--ad-over-step", action="store_true",
                    help="AD at stratified uniform points of [-h, h] (its mean estimates the differences' secant)")
    ap.add_argument("--fd-spp", type=int, default=None, help="samples of each side of a difference (4 × --spp)")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--lights", nargs="*", default=["point"])
    ap.add_argument("--kinds", nargs="*", default=list(KINDS))
    ap.add_argument("--integrators", nargs="*", default=["direct_projective"])
    ap.add_argument("--tri-y", type=float, default=-1.0,
                    help="height of the triangle's base edge (-1: resting on the floor)")
    ap.add_argument("--without", nargs="*", default=[], choices=("floor", "sphere", "triangle"),
                    help="leave these objects out of the scene")
    ap.add_argument("--light-radius", type=float, default=None,
                    help="radius of the gradient emitters, of the scene diagonal (native.lights.GRAD_LIGHT_RADIUS)")
    ap.add_argument("--md", default=None, help="write the table (Markdown) into this file")
    ap.add_argument("--table-from", default=None, metavar="LOG",
                    help="no measurement: make the --md table from the lines earlier runs printed (comma-separated "
                         "logs; a later log's row replaces an earlier row of the same settings)")
    a = ap.parse_args(argv)
    args = argv if argv is not None else sys.argv[1:]
    cmd = "python -m tachyon2mi.bench.native_gradients " + " ".join(
        f"'{x}'" if " " in x else x for x in args)
    rows = []
    if a.light_radius is not None:
        from ..native import lights as lightmod
        lightmod.GRAD_LIGHT_RADIUS = float(a.light_radius)      # this process only
    if a.table_from:
        rows, cmds = _rows_from_log(a.table_from)
        cmd = "; ".join(cmds) or cmd
    else:
        print("# command: " + cmd, flush=True)
        for light in a.lights:
            for kind in [k.replace("_", " ") for k in a.kinds]:
                if not applicable(light, kind):
                    continue
                for integ in a.integrators:
                    t0 = time.perf_counter()
                    try:
                        r = measure(light, kind, integ, tuple(a.res), a.spp, a.seeds, a.fd_spp, a.tri_y, a.boundary,
                                    guiding=a.guiding, without=tuple(a.without), h=a.h, sampler=a.sampler,
                                    sppp=a.sppp, sppi=a.sppi, over_step=a.ad_over_step)
                        notes = (["without " + ", ".join(a.without)] if a.without else []) + \
                            ([f"light radius {a.light_radius:g}"] if a.light_radius is not None else [])
                        if notes:
                            r["kind"] += " (" + "; ".join(notes) + ")"
                    except Exception as e:          # a row that fails is reported, the rest go on
                        msg = str(e).strip().splitlines()
                        r = {"light": light, "kind": kind, "integrator": integ,
                             "error": msg[-1] if msg else type(e).__name__}
                    rows.append(r)
                    print(_line(r) + f" [{time.perf_counter() - t0:.0f} s]", flush=True)
                    if "ad_values" in r:        # per seed, for a look at the tails (not parsed)
                        print("#   AD per seed: " + " ".join(f"{x:+.4g}" for x in r["ad_values"])
                              + "; FD per seed: " + " ".join(f"{x:+.4g}" for x in r["fd_values"]), flush=True)
    if a.md:
        write_md(a.md, table(rows, cmd, _cpu()))
    return 0


def _key(r):
    """Rows of the same light, parameter, integrator and AD point replace each other."""
    return (r["light"], r["kind"], r["integrator"], bool(r.get("over_step")))


def _rows_from_log(paths):
    """Rows and command lines printed by earlier runs (comma-separated logs; a ``.md``
    file gives its table's rows and command). A row of a later source replaces the rows of
    earlier sources with the same light, parameter, integrator and AD point (at 0 or over the
    step); one source's rows all stay."""
    rows, cmds = [], []
    for path in paths.split(","):
        new, c = _rows_from_md(path) if path.endswith(".md") else _rows_from_one_log(path)
        rows = _merged(rows, new)
        cmds += [x for x in c if x not in cmds]
    return rows, cmds


def _merged(rows, new):
    """``rows`` with each row of ``new`` put in place of the rows of its key (in the first
    one's place); rows of new keys go at the end."""
    by_key = {}
    for r in new:
        by_key.setdefault(_key(r), []).append(r)
    out, done = [], set()
    for r in rows:
        k = _key(r)
        if k not in by_key:
            out.append(r)
        elif k not in done:
            out += by_key[k]
            done.add(k)
    return out + [r for r in new if _key(r) not in done]


def _with_defaults(r):
    """Old rows name no sppp/sppi/h: the boundary factor's and the kind's."""
    n = max(1, int(round(r["spp"] * r["boundary"])))
    r.setdefault("sppp", n)
    r.setdefault("sppi", n)
    r.setdefault("sampler", "independent")
    base = r["kind"].split(" (")[0]
    if r.get("h") is None and base in KINDS:
        r["h"] = KINDS[base][2]
    if "rel_err" not in r:
        r["rel_err"] = abs(r["ad"] - r["fd"]) / max(abs(r["fd"]), 1e-30)
    return r


def _rows_from_md(path):
    """The rows and command of the table between :data:`MARK` in a Markdown file."""
    import re
    text = open(path, encoding="utf-8").read()
    if MARK[0] not in text:
        return [], []
    body = text.split(MARK[0], 1)[1].split(MARK[1], 1)[0]
    m = re.search(r"^Command: `(.*)`; CPU:", body, re.M)
    cmds = [c.strip() for c in m[1].split("; python ")] if m else []
    cmds = [c if c.startswith("python ") else "python " + c for c in cmds]
    rows = []
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("| ") else []
        if len(cells) < 9 or cells[0] == "light" or "failed" in cells[3]:
            continue
        pct = lambda c: float(c.replace("%", "").replace("*", "").strip()) / 100
        r = {"light": cells[0], "kind": cells[1], "integrator": cells[2].strip("`"),
             "ad": float(cells[3]), "fd": float(cells[4]), "ad_spread": pct(cells[5]), "fd_spread": pct(cells[6]),
             "rel_err": pct(cells[7])}          # as the table states it (AD, FD are rounded there)
        head, *extra = [x.strip() for x in cells[-1].split(",")]
        nums = [x.strip() for x in head.split("/")]
        if "×" in nums[0]:                    # old cell: interior × boundary factor / FD spp / seeds
            sppc, b = (x.strip() for x in nums[0].split("×"))
            r.update(spp=int(sppc), boundary=float(b), fd_spp=int(nums[1]), seeds=int(nums[2]))
        else:                                 # sppc / sppp / sppi / FD spp / seeds
            r.update(spp=int(nums[0]), sppp=int(nums[1]), sppi=int(nums[2]), fd_spp=int(nums[3]), seeds=int(nums[4]))
            r["boundary"] = r["sppp"] / max(r["spp"], 1)
        for x in extra:
            if x.startswith("h "):
                r["h"] = float(x[2:])
            elif x == "AD over ±h":
                r["over_step"] = True
            elif x:
                r["sampler"] = x
        rows.append(_with_defaults(r))
    return rows, cmds


def _rows_from_one_log(path):
    """The rows and command lines one earlier run printed."""
    import re
    pat = re.compile(r"^(\S+)\s+(.+?)\s+(direct_projective|prb_projective)\s+AD (\S+) \(±(\S+) %\) "
                     r"FD (\S+) \(±(\S+) %\) err (\S+) % spp (\d+)x(\S+) fd (\d+) seeds (\d+)"
                     r"(?: sppp (\d+) sppi (\d+) sampler (\S+) h (\S+))?( AD over the step)?")
    rows, cmds = [], []
    for line in open(path, encoding="utf-8", errors="replace"):
        line = re.sub(r"\x1b\[[0-9;]*m", "", line)       # Mitsuba's coloured log lines
        if line.startswith("# command: "):
            cmds.append(line[len("# command: "):].strip())
        m = pat.match(line.strip())
        if m:
            ad, fd = float(m[4]), float(m[6])
            r = {"light": m[1], "kind": m[2].strip(), "integrator": m[3], "ad": ad, "fd": fd,
                 "ad_spread": float(m[5]) / 100, "fd_spread": float(m[7]) / 100, "spp": int(m[9]),
                 "boundary": float(m[10]), "fd_spp": int(m[11]), "seeds": int(m[12])}
            if m[13]:
                r.update(sppp=int(m[13]), sppi=int(m[14]), sampler=m[15], h=float(m[16]), over_step=bool(m[17]))
            rows.append(_with_defaults(r))
    return rows, cmds


def _cpu() -> str:
    """The CPU model, its count and SIMD width (docs_tables.machine)."""
    from .. import docs_tables
    return docs_tables.machine().describe()


if __name__ == "__main__":
    raise SystemExit(main())
