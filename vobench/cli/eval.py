"""``vobench eval REF EST``: score an estimated trajectory against a reference, as evo_rpe / evo_ape do.

Defaults equal evo's (relation trans_part, delta 1 frame, no alignment, t_max_diff 0.01 s =
:data:`vobench.trajectory.ASSOCIATION_TOLERANCE_S`, the tolerance every vobench scoring uses).
``--json`` prints one JSON object on stdout with evo's statistic names.

Matching is never silent: the output states how many reference poses were matched; an
estimate matching fewer than ``--min-coverage`` of them (default
:data:`vobench.trajectory.MIN_COVERAGE`) is refused, because its score would describe a subset
(e.g. stamps written with too few decimals, or a wrong clock offset); an ambiguous match (frames
closer than twice the tolerance) is refused unless ``--allow-ambiguous``.
"""

from __future__ import annotations

import argparse

from vobench.evaluate import PoseRelation
from vobench.formats import FORMATS
from vobench.pairs import DeltaUnit
from vobench.trajectory import ALIGN_MODES, ASSOCIATION_TOLERANCE_S, MIN_COVERAGE

__all__ = ["add_parser", "run"]

# the CLI's choices are the library's closed sets (none of these modules imports scipy or pandas)
_RELATIONS = tuple(r.value for r in PoseRelation)
_UNITS = tuple(u.value for u in DeltaUnit)
_ALIGN = ALIGN_MODES
_FORMATS = FORMATS


def add_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ref", metavar="REF", help="reference (ground-truth) trajectory file")
    parser.add_argument("est", metavar="EST", help="estimated trajectory file")
    parser.add_argument("--ref-format", choices=_FORMATS, default="tum",
                        help="format of REF: tum 'stamp tx ty tz qx qy qz qw', kitti 12 values of [R|t], "
                             "euroc ground-truth csv (t[ns], p, q w,x,y,z)")
    parser.add_argument("--est-format", choices=_FORMATS, default="tum", help="format of EST (as --ref-format)")
    parser.add_argument("--metric", choices=("rpe", "ape", "kitti"), default="rpe",
                        help="rpe: relative pose error (evo_rpe); ape: absolute pose error (evo_ape); "
                             "kitti: KITTI odometry t_rel (%%) / r_rel (deg/100 m) over 100..800 m segments")
    parser.add_argument("--relation", choices=_RELATIONS, default="trans_part",
                        help="pose relation (evo's -r): translation part (m), rotation part / full "
                             "transformation (Frobenius, unitless), rotation angle (deg/rad), point distance "
                             "(m) or point distance error ratio (%%, RPE only)")
    parser.add_argument("--delta", type=float, default=1.0,
                        help="RPE pair distance (evo's -d), in --unit")
    parser.add_argument("--unit", choices=_UNITS, default="frames",
                        help="unit of --delta (evo's -u); seconds is vobench's: the first pose at least "
                             "delta - tol later, kept if at most delta + tol later")
    parser.add_argument("--delta-tol", type=float, default=0.1,
                        help="relative delta tolerance (evo's -t) for meters/degrees/radians all-pairs and seconds")
    parser.add_argument("--all-pairs", action="store_true",
                        help="RPE: use all pairs at distance delta instead of consecutive ones (evo's --all_pairs)")
    parser.add_argument("--pairs-from-reference", action="store_true",
                        help="RPE: select the pairs on the reference instead of the estimate "
                             "(evo's --pairs_from_reference)")
    parser.add_argument("--align", choices=_ALIGN, default="none",
                        help="align the estimate first: se3 (evo -a), sim3 (evo -as), scale (evo -s alone: "
                             "positions times the Sim(3) scale), origin (evo --align_origin)")
    parser.add_argument("--n-to-align", type=int, default=-1,
                        help="fit the alignment on the first N matched poses only (-1: all; evo's --n_to_align)")
    parser.add_argument("--t-max-diff", type=float, default=ASSOCIATION_TOLERANCE_S,
                        help="maximum timestamp difference in s for associating poses (evo's --t_max_diff; "
                             "vobench's one association tolerance)")
    parser.add_argument("--t-offset", type=float, default=0.0,
                        help="time offset in s added to the estimate's stamps for association (evo's --t_offset)")
    parser.add_argument("--allow-ambiguous", action="store_true",
                        help="match a stamp with two frames within --t-max-diff to the nearer one, and one frame "
                             "with several poses, as evo does (refused by default)")
    parser.add_argument("--min-coverage", type=float, default=MIN_COVERAGE, metavar="FRACTION",
                        help="refuse to score when fewer than this fraction of the reference poses are matched "
                             "(0: score whatever matches, as evo)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object (rmse, mean, median, std, min, max, sse, counts, scale)")


def _format_table(res, ref_name: str, est_name: str, n_ref: int, n_est: int) -> str:
    from vobench.evaluate import STATISTICS

    head = res.metric.upper()
    if res.relation is not None:
        head += f" w.r.t. {res.relation.value}" + (f" ({res.unit})" if res.unit else " (unitless)")
    if res.metric == "rpe":
        s = res.settings
        head += f", delta {s['delta']:g} {s['delta_unit']}, {'all' if s['all_pairs'] else 'consecutive'} pairs"
    lines = [head, f"  reference {ref_name}", f"  estimate  {est_name}"]
    count = {"rpe": "pairs", "ape": "values", "kitti": "segments"}[res.metric]
    lines.append(f"  {res.n_matched} matched poses of {n_ref} reference / {n_est} estimate poses "
                 f"({res.n_matched / max(n_ref, 1):.1%} of the reference), {res.n_pairs} {count}")
    if res.alignment is not None:
        al = res.alignment
        lines.append(f"  alignment {al.mode}" + (f", scale {al.scale:.6f}" if al.mode in ("sim3", "scale") else ""))
    if res.metric == "kitti":
        lines.append(f"  {'t_rel':>8}  {res.stats['t_rel']:.6f} %")
        lines.append(f"  {'r_rel':>8}  {res.stats['r_rel']:.6f} deg/100m")
    for name in STATISTICS:
        lines.append(f"  {name:>8}  {res.stats[name]:.6f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from vobench.errors import AssociationError, ConfigError
    from vobench.evaluate import evaluate, uses_rotations
    from vobench.formats import read_trajectory

    if args.n_to_align != -1 and args.n_to_align < 1:
        raise ConfigError(f"--n-to-align must be -1 (all poses) or a number of poses >= 1, got {args.n_to_align}")
    if not 0.0 <= args.min_coverage <= 1.0:
        raise ConfigError(f"--min-coverage must be a fraction in [0, 1], got {args.min_coverage}")
    # an APE of the positions reads no rotation: their text is then checked, not converted
    defer = not uses_rotations(args.metric, args.relation, args.align)
    ref = read_trajectory(args.ref, args.ref_format, defer_rotations=defer)
    est = read_trajectory(args.est, args.est_format, defer_rotations=defer)
    res = evaluate(ref, est, metric=args.metric, relation=args.relation, delta=args.delta, unit=args.unit,
                   all_pairs=args.all_pairs, pairs_from_reference=args.pairs_from_reference, align=args.align,
                   n_to_align=args.n_to_align, t_max_diff=args.t_max_diff, t_offset=args.t_offset,
                   rel_delta_tol=args.delta_tol, allow_ambiguous=args.allow_ambiguous)
    coverage = res.n_matched / max(len(ref), 1)
    if coverage < args.min_coverage:
        raise AssociationError(
            f"{args.est}: matched {res.n_matched} of {len(ref)} reference poses ({coverage:.1%}; the estimate has "
            f"{len(est)}) within --t-max-diff {args.t_max_diff:g} s, below --min-coverage {args.min_coverage:g}: the "
            f"score would describe a subset. Check the stamps (decimals written, clock offset: --t-offset) or pass "
            f"--min-coverage 0 to score the matched poses only")
    if args.json:
        import json

        print(json.dumps({**res.to_dict(), "n_reference": len(ref), "n_estimate": len(est), "coverage": coverage}))
    else:
        print(_format_table(res, args.ref, args.est, len(ref), len(est)))
    return 0
