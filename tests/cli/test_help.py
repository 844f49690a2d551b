"""``--help`` is fast and plain: no torch before parsing, no docstring markup, honest defaults."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

import aarmvs

SRC = Path(aarmvs.__file__).resolve().parents[1]
COMMANDS = ("demo", "depth", "evaluate", "import", "reconstruct", "synth", "train", "weights")


def _run(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)


def test_building_the_parser_imports_no_torch() -> None:
    result = _run("import sys; from aarmvs.cli import build_parser; build_parser(); "
                  "print(sorted(m for m in ('torch', 'numpy', 'scipy', 'matplotlib') if m in sys.modules))")
    assert result.stdout.strip() == "[]"


def test_depth_help_answers_within_a_second() -> None:
    """The CPU seconds of ``aarmvs depth --help`` (user + system, its own process): what answering costs,
    which a busy machine does not change, unlike the wall time it waits for a core (importing torch alone
    costs about 3 CPU seconds on a Zen 1 core)."""
    best = float("inf")
    for _ in range(3):  # the best of three
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        result = _run("import sys; from aarmvs.cli import main; sys.argv = ['aarmvs', 'depth', '--help']; main()")
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        best = min(best, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
        assert "--num-depths" in result.stdout
    assert best < 1.0, f"aarmvs depth --help took {best:.2f} CPU seconds"


@pytest.mark.parametrize("command", COMMANDS)
def test_help_is_plain_prose(command: str, capsys) -> None:
    from aarmvs.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    text = capsys.readouterr().out
    assert ":class:" not in text and ":func:" not in text and ":mod:" not in text and "``" not in text
    assert "(default: None)" not in text


def test_required_output_shows_no_default(capsys) -> None:
    from aarmvs.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["depth", "--help"])
    text = capsys.readouterr().out
    output_help = text[text.index("--output OUTPUT"):text.index("depth maps:")]
    assert "default" not in output_help
    assert "(default: 800x600)" in " ".join(text.split())


def test_reconstruct_help_gives_the_presets_values(capsys) -> None:
    from aarmvs.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["reconstruct", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(preset dtu: 512, tanks: 512, blendedmvs: 128, general: 192, fast: 64)" in text
    assert "tanks: 1024x544 or 960x544" in text
    assert "(preset dtu: 0.3, tanks: 0.2, blendedmvs: 0.2, general: 0.3, fast: 0.3)" in text


def test_evaluate_defaults_come_from_the_dataclasses() -> None:
    from aarmvs.cli import build_parser
    from aarmvs.cli.evaluate import options_from_args
    from aarmvs.evaluation.options import DepthMetricOptions, DtuOptions, ReportOptions, TanksOptions

    cloud, depth, report = options_from_args(build_parser().parse_args(["evaluate", "P", "--gt", "G", "-o", "O"]))
    assert cloud.dtu == DtuOptions() and cloud.tanks == TanksOptions()
    assert depth == DepthMetricOptions() and report == ReportOptions()
    given = build_parser().parse_args(["evaluate", "P", "--gt", "G", "-o", "O", "--dtu-thin", "0.4", "--seed", "3",
                                       "--abs-thresholds", "1", "2", "--no-plots", "--view-plots", "2"])
    cloud, depth, report = options_from_args(given)
    assert (cloud.dtu.thin_distance, cloud.dtu.seed, cloud.seed) == (0.4, 3, 3)
    assert depth.abs_thresholds == (1.0, 2.0) and not report.plots and report.max_view_plots == 2


def test_import_flags_map_onto_the_options() -> None:
    from aarmvs.cli import build_parser
    from aarmvs.cli._options import given_options
    from aarmvs.io.importers.options import ImportOptions

    args = build_parser().parse_args(["import", "S", "-o", "O", "--format", "idr", "--depth-min", "2",
                                      "--depth-max", "5", "--pairs", "p.txt"])
    options = ImportOptions(**given_options(args, ImportOptions))
    assert options == ImportOptions(format="idr", depth_min=2.0, depth_max=5.0, pairs=Path("p.txt"))


def test_every_fusion_field_is_a_reconstruct_flag() -> None:
    from aarmvs.cli import build_parser
    from aarmvs.cli.reconstruct import options_from_args

    args = build_parser().parse_args(["reconstruct", "S", "-o", "O", "--preset", "tanks", "--levels", "2", "3",
                                      "--normal-max-tilt", "60", "--no-eval-plots", "--ref-views", "none"])
    options = options_from_args(args)
    assert options.fusion.levels == (2, 3) and options.fusion.normal_max_tilt == 60.0
    assert options.fusion.confidence_threshold == 0.2  # the tanks preset's, not the dataclass default (0.3)
    assert not options.evaluation.plots and options.depth.ref_views is None


def test_a_wrong_weights_path_is_refused_before_torch_loads(tmp_path: Path) -> None:
    result = _run(f"import sys; from aarmvs.cli import main; code = main(['weights', 'info', {str(tmp_path)!r}]); "
                  "print(code, 'torch' in sys.modules)")
    assert result.stdout.split() == ["2", "False"]
    assert f"{tmp_path}: a folder, but not a training checkpoint" in result.stderr


def test_the_program_ends_after_its_command_with_the_exit_handlers_run(tmp_path: Path) -> None:
    """As the program (no argv given) ``main`` ends the process: the exit code, the exit handlers and the
    output are those of a normal exit; nothing after it runs (the interpreter's teardown is skipped)."""
    code = ("import atexit, sys; atexit.register(lambda: print('exit handler ran')); from aarmvs.cli import main; "
            f"sys.argv = ['aarmvs', 'weights', 'info', {str(tmp_path)!r}]; print('started', end=' '); main(); "
            "print('after main')")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env=dict(os.environ, PYTHONPATH=str(SRC)))
    assert result.returncode == 2 and result.stdout == "started exit handler ran\n", result
    assert result.stderr.startswith("aarmvs weights: error: ")
