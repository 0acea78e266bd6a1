"""Suite-wide test configuration: which tests are ``slow``, which are ``serial``.

``make test-fast`` (``-m "not slow"``) must stay under a minute on 2 cores, so every test
that plays a whole game, starts processes or takes more than about 2 s is marked slow;
``make test`` (and CI) still runs everything. ``tests/integration/`` is slow as a whole
(its own conftest marks it); the other slow tests are listed here, each with why, so
that their files need no change.

``make test`` runs the suite in two parts: everything but the ``serial`` tests on two
pytest-xdist workers (``-n 2``: a lockstep game's outcome and the unit tests' asserts do
not depend on how fast the machine is, only its wall time does), then the ``serial`` tests
alone, one at a time, as before: those that assert on wall-clock time (a lease, a
timeout, a rate, a performance guard) or play in real time, whose outcome a second test
beside them could change. The integration tests mark themselves; the others are listed in
SERIAL here. A plain ``pytest`` runs everything one at a time, serial or not.

A name listed here that no longer matches a collected test fails the collection (a renamed
test must not silently become fast, or parallel).
"""

from __future__ import annotations

import os

import pytest

# node id (a file, or file::test without parameters) -> why it is slow
SLOW: dict[str, str] = {
    "tests/sim/test_game.py": "plays whole games (in process and through the CLI)",
    "tests/sim/test_autopilot.py::test_cli_bad_input_is_one_line": "starts processes",
    "tests/sim/test_autopilot.py::test_cli_port_in_use_is_one_line": "starts processes",
    "tests/sim/test_autopilot.py::test_pymavlink_mavutil_ground_station": "starts an autopilot process",
    "tests/sim/test_autopilot.py::test_mavsdk_flies_the_simulated_autopilot": "starts an autopilot and mavsdk_server",
    # the same tests once sim/autopilot is a package (issue 7, mavlink)
    "tests/sim/autopilot/test_shell.py::test_cli_bad_input_is_one_line": "starts processes",
    "tests/sim/autopilot/test_shell.py::test_cli_port_in_use_is_one_line": "starts processes",
    "tests/sim/autopilot/test_shell.py::test_pymavlink_mavutil_ground_station": "starts an autopilot process",
    "tests/sim/autopilot/test_shell.py::test_mavsdk_flies_the_simulated_autopilot":
        "starts an autopilot and mavsdk_server",
    "tests/protocol/test_scenario.py::test_cli_bad_scenario_exit_2_no_traceback": "starts processes",
    "tests/protocol/test_messages.py::test_fuzz_maps_only_wire_error": "~2-4 s of Hypothesis examples",
    "tests/fusion/test_placement.py::test_rotated_problem_gives_the_rotated_answer": "~3 s of X0* optimisation",
    "tests/fusion/test_placement.py::test_same_rng_seed_same_answer": "~2 s of X0* optimisation",
    "tests/fusion/test_placement.py::test_ugvs_end_clear_of_grown_obstacles_uavs_may_not": "~2 s of X0* optimisation",
    "tests/fusion/test_placement.py::test_two_sensors_beat_brute_force_over_a_coarse_grid_of_layouts":
        "~1.5 s each of brute force",
    "tests/sim/test_render.py::test_render_animation": "~2-4 s of rendering",
    "tests/sim/test_render.py::test_render_frames_files_and_determinism": "~2 s of rendering",
    "tests/sim/test_world.py::test_determinism_same_seed_same_game": "plays two whole worlds",
    # tests the other engineers of issue 7 add (checked once their files are here)
    "tests/sim/test_batch.py::test_batch_writes_everything_and_resumes": "plays batches of games",
    "tests/sim/test_batch.py::test_bad_input_is_one_line_and_writes_nothing": "starts processes",
    "tests/sim/test_batch.py::test_bad_scenario_is_one_line": "starts processes",
    "tests/viz/test_live.py": "plays games live in Foxglove, starts processes",
    "tests/viz/test_layout_and_cli.py::test_help_and_bad_flag": "starts processes",
}


# node id -> why it must run alone (``make test`` runs these after the parallel part, one at a time)
SERIAL: dict[str, str] = {
    "tests/agents/test_planner.py::test_planning_round_is_fast": "performance guard on wall time",
    "tests/agents/test_decomposition.py::test_build_and_label_are_fast": "performance guard on wall time",
    "tests/fusion/test_tracker.py::test_benchmark_50_tracks_100_measurements": "performance guard on wall time",
    "tests/sim/test_render.py::test_frame_time_budget": "performance guard on wall time",
    "tests/protocol/test_stopflag.py::test_a_storm_of_sigterms_stops_the_process_cleanly": "signals within 0.7 s",
    "tests/bridge/test_mavlink_io.py::test_link_refused_is_one_line_and_quiet": "asserts < 1 s of wall time",
    "tests/sim/autopilot/test_server.py::test_server_udp_out_like_sitl": "answers within 1 s of wall time",
    "tests/viz/test_live.py::test_launched_game_live_in_foxglove": "a live view of a game, wall-clock lingers",
    "tests/viz/test_live.py::test_sim_play_serves_the_in_process_game": "a live view of a game, wall-clock lingers",
}


def _matches(nodeid: str, key: str) -> bool:
    return nodeid == key or nodeid.startswith((key + "::", key + "["))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    files = {item.nodeid.split("::")[0] for item in items}
    for name, table, mark in (("SLOW", SLOW, pytest.mark.slow), ("SERIAL", SERIAL, pytest.mark.serial)):
        used: set[str] = set()
        for item in items:
            for key in table:
                if _matches(item.nodeid, key):
                    item.add_marker(mark)
                    used.add(key)
        # only a test whose file was collected can be missing (pytest tests/agents collects no sim file)
        stale = [k for k in table if k not in used and k.split("::")[0] in files and "::" in k]
        if stale:
            raise pytest.UsageError(f"tests/conftest.py {name} lists tests that do not exist: {', '.join(stale)}")


@pytest.fixture(autouse=True, scope="session")
def _no_default_credentials(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Nodes look for credentials in ``$XDG_CONFIG_HOME/mtt/<game>/`` (protocol/identity.py):
    a set a developer made there must not leak into the tests' processes (every child
    inherits this environment)."""
    os.environ["XDG_CONFIG_HOME"] = str(tmp_path_factory.mktemp("xdg-config"))
