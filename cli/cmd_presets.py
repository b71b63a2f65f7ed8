"""``undertone presets``: list the library, show one preset, validate a file."""

from __future__ import annotations

from engine import presets


def register(sub) -> None:
    p = sub.add_parser("presets", help="list, show or validate presets",
                       description="With no action, list the preset library.")
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    show = actions.add_parser("show", help="print a preset's parameters")
    show.add_argument("name")
    val = actions.add_parser("validate", help="check a preset file")
    val.add_argument("file")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.action == "show":
        _show(presets.load(args.name))
    elif args.action == "validate":
        pre = presets.load(args.file)
        print(f"{args.file}: valid preset {pre.name!r}")
    else:
        names = presets.available()
        width = max((len(n) for n in names), default=0)
        for name in names:
            print(f"{name:<{width}}  {presets.load(name).description}")
    return 0


def _show(pre) -> None:
    s, f, b = pre.string, pre.friction, pre.body
    sigma0, sigma1 = s.loss_rates()
    lines = [
        f"{pre.name}: {pre.description}",
        f"  source            {pre.source}",
        f"  length            {s.length_m:g} m",
        f"  open f0           {s.f0_hz:g} Hz",
        f"  tension           {s.tension_n:.4g} N",
        f"  linear density    {s.linear_density_kg_m * 1e3:.4g} g/m",
        f"  impedance Z0      {s.impedance_kg_s:.4g} kg/s",
        f"  wave speed        {s.wave_speed_mps:.4g} m/s",
        f"  inharmonicity B   {s.inharmonicity:.3g}",
        f"  T60               {s.t60_low_s:g} s at {s.t60_low_hz:g} Hz, "
        f"{s.t60_high_s:g} s at {s.t60_high_hz:g} Hz "
        f"(sigma0 {sigma0:.3g} 1/s, sigma1 {sigma1:.3g} 1/s/Hz^2)",
        f"  friction          {f.law}: mu_s {f.mu_s:g}, mu_d {f.mu_d:g}, v0 {f.v0_mps:g} m/s",
        f"  body              {len(b.modes)} modes, direct {b.direct:g}",
    ]
    for m in b.modes:
        lines.append(f"    {m.freq_hz:7.1f} Hz  Q {m.q:5.1f}  gain {m.gain:g}")
    for key, value in pre.bow.items():
        lines.append(f"  {key:<17} {value:g}")
    print("\n".join(lines))
