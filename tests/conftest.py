import os
import sys

# the tests import the project from the checkout even when it is not installed
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# Longest modules first. The README's command runs the suite in two processes, a module's tests
# in one of them (--dist loadfile: they share its sweeps); modules are handed out in collection
# order, so a long module collected last (test_result_safety sorts near the end) ran alone at
# the end while the other process idled. Handing out the longest first (LPT scheduling) keeps
# both busy to the end. The ranks are the modules' measured times on 2 cores (a fresh clone,
# 2026-12-18, --durations=0), longest first;
# modules not listed follow in their usual order. Only the order changes: every test runs.
LONGEST_FIRST = ("test_result_damage.py", "test_result_safety.py", "test_sweep.py", "test_compare.py",
                 "test_scene_pipeline.py", "test_scene_files.py", "test_commands.py", "test_cli.py",
                 "test_timeseries.py", "test_any_scene_analyses.py", "test_accuracy_control.py",
                 "test_hostile_input.py", "test_intervals.py", "test_analysis.py", "test_scene_3d.py",
                 "test_figures.py",
                 "test_identifiability.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))     # stable: keeps order within
