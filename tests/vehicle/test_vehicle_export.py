"""``examples.vehicle_export``: the generated vehicle filter and model close the loop in C as documented."""

import subprocess

from tests.conftest import COMPILER, needs_cc


@needs_cc
def test_vehicle_example_passes_the_obstacle_in_c(tmp_path):
    from examples.vehicle_export.generate import MAIN, generate

    generate(tmp_path)
    subprocess.run([COMPILER, "-std=c99", "-O2", f"-I{tmp_path}", str(MAIN), "vehicle_filter.c", "vehicle_rk4.c",
                    "-o", "demo", "-lm"], cwd=tmp_path, check=True, capture_output=True, timeout=300)  # as documented
    last = subprocess.run(["./demo"], cwd=tmp_path, check=True, capture_output=True, text=True).stdout.splitlines()[-1]
    steps, clearance = last.split(";")[0], float(last.split("disk ")[1].split(" m")[0])
    assert steps == "150 steps: 150 optimal, 0 relaxed, 0 infeasible"
    assert 0.0 < clearance < 0.5        # the filter brings the car close to the disk, never into it
