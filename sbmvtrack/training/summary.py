"""The end-of-run summary as the few lines printed to the terminal (``summary.json`` holds all of it)."""

from __future__ import annotations


def fmt_duration(seconds: float) -> str:
    """'1h02m03s', or '2m03s' under an hour."""
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def format_summary(s: dict) -> str:
    """The summary's headline, loss trend, skipped steps, validation loss and output files."""
    state = "stopped (signal)" if s["interrupted"] else f"finished ({s['stop_reason']})"
    lines = [f"training {state}: {s['name']}, step {s['steps']} ({s['epochs_done']:.2f} epochs), "
             f"{s['steps_this_session']} steps in {fmt_duration(s['seconds'])}, {s['pairs_per_s']:.1f} pairs/s, "
             f"{s['world_size']} process(es), global batch {s['global_batch']}"]
    first, last = s["first_log"], s["last_log"]
    if first and last:
        lines.append(f"  loss {first['loss']:.4f} (step {first['step']}) -> {last['loss']:.4f} (step {last['step']});"
                     f" r_ew {first['r_ew']:.4f} -> {last['r_ew']:.4f}")
    lines.append(f"  skipped NaN/Inf steps: {s['nan_steps']}" + (
        f"; fp16 overflow steps (skipped, scale lowered): {s['overflow_steps']}" if s.get("overflow_steps") else ""))
    if s.get("last_val"):
        lines.append(f"  validation loss at step {s['last_val']['step']}: {s['last_val']['loss']:.4f}")
    if "peak_memory_gib" in s:
        lines.append(f"  peak GPU memory: {s['peak_memory_gib']:.2f} GiB")
    lines.append(f"  checkpoint: {s['checkpoint']}")
    if s.get("model"):
        lines.append(f"  inference weights: {s['model']}")
    if s["interrupted"]:
        lines.append(f"  continue with: sbmvtrack train CONFIG --output {s['run_dir']} --resume")
    return "\n".join(lines)
