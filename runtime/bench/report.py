"""The printed report of ``ehafdd bench``: the methods' table, the pipeline's lines, the campaign
and fleet rows, the targets and the notes (:func:`format_report`)."""

from __future__ import annotations


def format_report(res: dict) -> str:
    """The printed tables: methods, derived multiples, targets."""
    mach = res["machine"]
    lines = [f"ehafdd bench: model {res['model']}, T = {res['T_s'] * 1e6:g} us; C loops over "
             f"{res['n_samples']:,} samples x {res['repeats']} repeats; per-step peers over "
             f"{res['n_python_steps']:,} samples x {res['python_repeats']}"
             + (" (--quick)" if res["quick"] else ""),
             f"machine: {mach['cpu']}, {mach['cpus']} CPUs; {mach['cc']}; CFLAGS {mach['cflags']}",
             "",
             f"{'method':<40} {'work':<8} {'ns/sample':>11} {'spread min-max':>21} "
             f"{'x bank':>9} {'x real':>8}  agrees (max rel. diff z, P)"]
    for m in res["methods"].values():
        work = "E1+E2+E3" if m["work"] == "bank" else "E1"
        if not m["available"]:
            lines.append(f"{m['label']:<40} {work:<8} {'n/a':>11}  {m['reason']}")
            continue
        s = m["ns_per_sample"]
        a = m["agreement"]
        agree = "-" if a is None else (
            f"{'yes' if a['ok'] else 'NO '} {a['z']:.1e}" + ("" if a["P"] is None
                                                            else f", {a['P']:.1e}")
            + f" ({a['over_samples']:,} samples)")
        lines.append(f"{m['label']:<40} {work:<8} {_fmt_ns(s['median']):>11} "
                     f"{_fmt_ns(s['min']) + ' - ' + _fmt_ns(s['max']):>21} "
                     f"{m['ratio_to_bank']:>8.2f}x {m['x_realtime']:>7.2f}x  {agree}")
    lines.append("('x bank': time relative to the generated bank doing the same work; "
                 "'x real': multiple of real time, T / time)")
    seen = []
    for m in res["methods"].values():
        if m["available"] and m["note"] and m["note"] not in seen:
            seen.append(m["note"])
            lines.append(f"{m['label']}: {m['note']}")
    p = res["pipeline"]
    cli = res["study_cli"]
    regen = res["regenerate"]
    mem = res["memory"]
    lines += ["",
              f"bank: {_fmt_ns(res['bank_ns_per_sample'])} ns per sample = "
              f"{res['bank_x_realtime']:.1f}x real time; truth simulation "
              f"{_fmt_ns(res['truth_ns_per_sample']['median'])} ns per sample",
              f"pipeline (truth + bank + evaluation, {p['duration_s']:g} s study in process, "
              f"{p['samples']:,} samples): {p['wall_s']['median']:.3f} s = "
              f"{p['x_realtime']:.1f}x real time (diagnosis {p['diagnosis']}); "
              f"{_fmt_ns(res['pipeline_ns_per_sample'])} ns per sample; "
              f"{res['pipeline_efficiency']:.2f} of max(truth, bank) timed in the same rounds "
              f"(median; rounds {p['efficiency_per_round']['min']:.2f}-"
              f"{p['efficiency_per_round']['max']:.2f}; against the bank's C-loop row and the "
              f"truth row: {res['pipeline_efficiency_against_rows']:.2f}; against the study's "
              f"own slower stage, its thread's CPU in the same run: "
              f"{res['pipeline_efficiency_in_study']:.2f}); process CPU "
              f"{p['cpu_s']['median']:.3f} s (load average {p['load_average'][0]:.1f} on "
              f"{res['machine']['cpus']} CPUs)",
              _together_line(res),
              f"ehafdd study {cli['duration_s']:g} s end to end, warm cache: "
              f"{cli['no_recording_s']['median']:.3f} s without recording, "
              f"{cli['recording_s']['median']:.3f} s with it",
              f"peak RSS of a {mem['duration_s']:g} s study: "
              + ("n/a" if mem["peak_rss_mb"] is None else f"{mem['peak_rss_mb']:.0f} MiB"),
              f"regenerate + compile from scratch: {regen['total_s']:.2f} s (generate "
              f"{regen['generate_s']:.2f} s, compile {regen['compile_s']:.2f} s; regenerated "
              f"files {'match' if regen['matches_committed'] else 'DIFFER FROM'} generated/)",
              *_campaign_lines(res.get("campaign")),
              *_fleet_lines(res.get("fleet")),
              *_hours_lines(res.get("hours")),
              "",
              f"{'target':<58} {'goal':>10} {'measured':>12}  met"]
    for t in res["targets"]:
        v = t["measured"]
        shown = "-" if v is None else (f"{v:.2f} {t['unit']}" if t["unit"] != "MiB"
                                       else f"{v:.0f} {t['unit']}")
        met = {True: "yes", False: "no", None: "-"}[t["met"]]
        lines.append(f"{t['description']:<58} {t['goal']:>10} {shown:>12}  {met}"
                     + (f"  ({t['note']})" if t["note"] else ""))
    lines.append("(same work: filterpy runs E1, E2 and E3 per sample like the bank; the second "
                 "filterpy line compares one filterpy E1 step with a whole bank sample)")
    pairs, paired = res["ratio_bank_to_floor_pairs"], res["ratio_bank_to_floor_per_repeat"]
    if pairs:
        lines.append(f"(bank / floor: the median of {pairs['n']} adjacent pairs of "
                     f"{res['ratio_bank_to_floor_pair_samples']:,}-sample runs, quartiles "
                     f"{pairs['q1']:.2f}-{pairs['q3']:.2f}x; from the C-loop rows' medians "
                     f"{res['ratio_bank_to_floor_rows']:.2f}x, within their rounds median "
                     f"{paired['median']:.2f}x, {paired['min']:.2f}-{paired['max']:.2f}x)")
    for note in res["notes"]:
        lines.append(f"note: {note}")
    lines.append("all methods agree with the generated bank" if res["all_agree"] else
                 f"DISAGREEMENT with the generated bank: {', '.join(res['disagree'])}")
    return "\n".join(lines)


def _together_line(res: dict) -> str:
    st = res["pipeline"]["stages_together"]
    return (f"truth and bank C loops alone {_fmt_ns(st['truth_ns']['median'])} and "
            f"{_fmt_ns(st['bank_ns']['median'])} ns per sample, both at once on two threads "
            f"{_fmt_ns(st['together_ns']['median'])} ns = {st['slowdown']:.2f}x the slower alone "
            f"(rounds {st['slowdown_per_round']['min']:.2f}-{st['slowdown_per_round']['max']:.2f}x): "
            f"the best pipeline_efficiency two threads reach on this machine now is "
            f"{res['pipeline_efficiency_limit_here']:.2f}; the pipeline is at "
            f"{res['pipeline_to_stages_together']:.2f} of its two stages run at once")


def _fmt_ns(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:,.1f}" if v < 1e5 else f"{v:,.0f}"


def _fleet_lines(row) -> list[str]:
    from .campaign import format_fleet
    return format_fleet(row)


def _hours_lines(row) -> list[str]:
    from .campaign import format_hours
    return format_hours(row)


def _campaign_lines(row) -> list[str]:
    if not row:
        return []
    from .campaign import format_campaign
    return format_campaign(row)
