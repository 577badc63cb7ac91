"""``ucmesl bench``: throughput benchmarks (JSON for scripts)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ucmesl_cli.cli.common import (
    ConfigOpt,
    JsonOpt,
    PresetOpt,
    SeedOpt,
    check_family,
    check_level,
    check_positive,
    check_run_options,
    compile_note,
    echo_json,
    resolve_config,
)
from ucmesl_cli.errors import UcmeslError

app = typer.Typer(help="Throughput benchmarks.", no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]})


@app.command("sim")
def sim(
    family: Annotated[str, typer.Option("--family", help="rubble, flood or urban.")] = "rubble",
    batch: Annotated[int, typer.Option("--batch", help="Episodes stepped in lockstep.")] = 64,
    steps: Annotated[int, typer.Option("--steps", help="Control steps per repeat.")] = 300,
    repeats: Annotated[int, typer.Option("--repeats", help="Timed repeats (median).")] = 3,
    workers: Annotated[int, typer.Option("--workers", help="Processes sharing the batch.")] = 1,
    degradation: Annotated[str, typer.Option("--degradation", help="none, low, medium, high.")
                           ] = "low",
    reference: Annotated[str | None, typer.Option(
        "--reference", help="Also time the LiDAR cast by pymunk: 'pymunk-rays'.")] = None,
    full: Annotated[bool, typer.Option(
        "--full", help="Also run the onboard estimation: SLAM, maps, o_t and g_t.")] = False,
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Robot-steps/s of world + physics + sensors with the 180-ray LiDAR (+ estimation)."""
    from ucmesl_cli.experiments.bench import bench_sim

    check_family(family)
    check_level(degradation)
    check_positive(batch, "--batch")
    check_positive(steps, "--steps")
    check_positive(repeats, "--repeats")
    check_positive(workers, "--workers")
    if workers > batch:
        raise UcmeslError(f"--workers ({workers}) cannot exceed --batch ({batch})")
    if reference not in (None, "pymunk-rays"):
        raise UcmeslError(f"unknown --reference {reference!r}; the only one is 'pymunk-rays'")
    cfg = resolve_config(preset, config)
    compile_note()
    result = bench_sim(cfg, family=family, batch=batch, steps=steps, level=degradation,
                       repeats=repeats, workers=workers, reference=reference, seed=seed,
                       full=full)
    if json_out:
        echo_json(result)
        return
    table = Table(title=f"bench sim: {family}, B={batch}, {steps} steps x {repeats}")
    table.add_column("component")
    table.add_column("ms / batch step", justify="right")
    table.add_column("share", justify="right")
    for k, v in result["breakdown_s_per_step"].items():
        table.add_row(k, f"{v * 1e3:.3f}", f"{result['breakdown_fraction'][k]:.0%}")
    console = Console()
    console.print(table)
    console.print(f"robot-steps/s (median): {result['robot_steps_per_s']:,.0f}")
    if "reference" in result:
        console.print(f"pymunk-rays reference: {result['reference']['robot_steps_per_s']:,.0f} "
                      f"robot-steps/s; speed-up x{result['speedup_vs_reference']:.2f} "
                      f"(LiDAR alone x{result['lidar_speedup_vs_reference']:.1f})")


@app.command("evolve")
def evolve(
    iters: Annotated[int, typer.Option("--iters", help="Timed iterations (after a warm-up).")
                     ] = 3,
    workers: Annotated[int, typer.Option("--workers", help="Worker processes (0: all cores).")
                       ] = 0,
    backend: Annotated[str, typer.Option("--backend", help="serial, process or ray.")
                       ] = "process",
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Seconds per MAP-Elites iteration, robot-steps/s, forward-pass genome-steps/s."""
    from ucmesl_cli.experiments.bench import bench_evolve

    check_positive(iters, "--iters")
    check_run_options(workers=workers)
    check_run_options(backend=backend)
    cfg = resolve_config(preset, config, default="quick")
    compile_note()
    result = bench_evolve(cfg, iters=iters, workers=workers, backend=backend, seed=seed)
    if json_out:
        echo_json(result)
        return
    console = Console()
    console.print(f"seconds per iteration (median of {iters}): "
                  f"{result['seconds_per_iteration']:.2f} s with {result['workers']} workers")
    console.print(f"robot-steps/s: {result['robot_steps_per_s']:,.0f}")
    console.print(f"forward pass: {result['forward_genome_steps_per_s']:,.0f} genome-steps/s")
    for name, p in result["projection_full_length_episodes"].items():
        console.print(f"{name} budget: {p['hours_here']:.2f} h here, "
                      f"{p['hours_32_cores']:.2f} h on 32 cores")


@app.command("runtime")
def runtime(
    archive: Annotated[Path | None, typer.Option(
        "--archive", help="Skill archive (default: a generated one of random genomes).")
                       ] = None,
    batch: Annotated[int | None, typer.Option(
        "--batch", help="Robots per call besides 1 (default: compute.batch).")] = None,
    calls: Annotated[int, typer.Option("--calls", help="Timed calls per measurement.")
                     ] = 2000,
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Per-step latency of the selector decision and the skill forward pass (Sec. 7.11)."""
    from ucmesl_cli.experiments.bench import bench_runtime

    if batch is not None:
        check_positive(batch, "--batch")
    check_positive(calls, "--calls")
    if archive is not None and not archive.exists():
        raise UcmeslError(f"no such file: {archive}")
    cfg = resolve_config(preset, config)
    compile_note()
    result = bench_runtime(cfg, archive=archive, batches=None if batch is None else (batch,),
                           calls=calls, seed=seed)
    if json_out:
        echo_json(result)
        return
    console = Console()
    if archive is None:
        console.print(f"archive: {result['archive']} (no --archive given)")
    else:
        console.print(f"archive: {result['archive']}, {result['elites']} elites, "
                      f"{result['connections_mean']:.0f} connections on average")
    console.print(f"learned selector: {result['learned_weights']}")
    table = Table(title=f"bench runtime: ms per control step, median / p99 of {calls} calls")
    for header in ("robots", "rule selector", "learned selector", "skill forward"):
        table.add_column(header, justify="right")
    for e in result["batches"]:
        cells = [e["selector_ms"]["rule"], e["selector_ms"]["learned"], e["skill_ms"]]
        table.add_row(str(e["batch"]), *(f"{c['median']:.4f} / {c['p99']:.4f}" for c in cells))
    table.add_row("paper", f"< {result['paper_ms']['selector']}",
                  f"< {result['paper_ms']['selector']}", f"~ {result['paper_ms']['skill']}")
    console.print(table)


@app.command("memory")
def memory(
    family: Annotated[str | None, typer.Option(
        "--family", help="rubble, flood or urban (default: all three).")] = None,
    batches: Annotated[str, typer.Option(
        "--batches", help="Two batch sizes, comma-separated (the slope between them).")
                       ] = "8,32",
    steps: Annotated[int, typer.Option("--steps", help="Control steps per run.")] = 100,
    degradation: Annotated[str, typer.Option("--degradation", help="none, low, medium, high.")
                           ] = "low",
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Peak resident memory per episode in flight (fresh process per batch size)."""
    from ucmesl_cli.config import FAMILIES
    from ucmesl_cli.experiments.bench import bench_memory

    families = FAMILIES if family is None else (check_family(family),)
    check_level(degradation)
    check_positive(steps, "--steps")
    try:
        sizes = tuple(int(b) for b in batches.split(","))
    except ValueError:
        raise UcmeslError(f"--batches must be two integers like 8,32, got {batches!r}") from None
    if len(sizes) != 2 or not 0 < sizes[0] < sizes[1]:
        raise UcmeslError(f"--batches must be two increasing positive sizes, got {batches!r}")
    cfg = resolve_config(preset, config)
    compile_note()
    result = bench_memory(cfg, families=families, batches=sizes, steps=steps,
                          level=degradation, seed=seed)
    if json_out:
        echo_json(result)
        return
    lo, hi = result["batches"]
    table = Table(title=f"bench memory: peak RSS, {steps} steps, fresh process per batch")
    for header in ("family", f"B = {lo}", f"B = {hi}", "per episode", "fixed"):
        table.add_column(header, justify="right")
    for fam, r in result["families"].items():
        table.add_row(fam, f"{r['peak_mb'][str(lo)]:.0f} MB", f"{r['peak_mb'][str(hi)]:.0f} MB",
                      f"{r['per_episode_mb']:.2f} MB", f"{r['fixed_mb']:.0f} MB")
    Console().print(table)


@app.command("forward")
def forward(
    calls: Annotated[int, typer.Option("--calls", help="Timed calls per figure (median).")
                     ] = 200,
    rows: Annotated[int, typer.Option("--rows", help="Rows of the second figure.")] = 1024,
    threads: Annotated[int | None, typer.Option(
        "--threads", help="numba threads of the parallel figure (default: numba's).")] = None,
    seed: SeedOpt = 0,
    json_out: JsonOpt = False,
) -> None:
    """Genome-steps/s of the NEAT forward pass on 64 paper-sized genomes, beside neat-python."""
    from ucmesl_cli.experiments.bench_forward import bench_forward

    check_positive(calls, "--calls")
    check_positive(rows, "--rows")
    if threads is not None:
        check_positive(threads, "--threads")
    compile_note()
    r = bench_forward(calls=calls, rows=rows, threads=threads, seed=seed)
    if json_out:
        echo_json(r)
        return
    console = Console()
    console.print(f"{r['genomes']} genomes: {r['hidden_nodes_mean']:.0f} hidden nodes, "
                  f"{r['connections_mean']:.0f} connections; median of {calls} calls")
    table = Table(title="bench forward: genome-steps/s")
    for header in ("case", "us / call", "genome-steps/s"):
        table.add_column(header, justify="right")
    table.add_row("64 rows, one thread", f"{r['us_per_call']:.1f}",
                  f"{r['genome_steps_per_s']:,.0f}")
    for kind in ("serial", "parallel"):
        case = r[f"rows_{kind}"]
        label = "one thread" if kind == "serial" else f"{r['numba_threads']} threads"
        table.add_row(f"{rows} rows, {label}", f"{case['us_per_call']:.1f}",
                      f"{case['genome_steps_per_s']:,.0f}")
    table.add_row(f"math.tanh alone ({r['tanh_alone']['calls']})",
                  f"{r['tanh_alone']['us']:.1f}", f"{r['tanh_alone']['genome_steps_per_s']:,.0f}")
    table.add_row("identity activations", "",
                  f"{r['identity_activations_genome_steps_per_s']:,.0f}")
    if r["neat_python"] is not None:
        table.add_row(f"neat-python {r['neat_python']['version']} activate",
                      f"{r['neat_python']['us_per_call']:.1f}",
                      f"{r['neat_python']['genome_steps_per_s']:,.0f}")
    console.print(table)
    console.print(f"max |action - reference|: {r['max_abs_diff_vs_reference']:.1e}")
    if r["neat_python"] is None:
        console.print(r["neat_python_note"])
    else:
        console.print(f"x{r['speedup_vs_neat_python']:,.0f} neat-python's activate; max "
                      f"|action - neat-python's|: {r['max_abs_diff_vs_neat_python']:.1e}")
