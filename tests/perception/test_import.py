"""``import perception`` works without torch; only the learned estimator needs it."""

import subprocess
import sys
import textwrap


def test_import_without_torch():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["torch"] = None  # any "import torch" now raises ImportError
        import numpy as np
        import perception
        est = perception.NoisyEstimator(["d"], std=0.1, seed=0)
        est(perception.Observation(state=np.zeros((2, 1)), state_names=("d",)))
        assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
        try:
            perception.LearnedEstimator(["d"], (8, 8))
        except ImportError:
            print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
