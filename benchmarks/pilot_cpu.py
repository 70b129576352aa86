"""CPU seconds of compress's serial part, the pilots (the automatic parameter choice, the plan with the
shared shapes' choice), measured in one process with ``time.process_time`` (docs/scale.md):

    .venv/bin/python benchmarks/pilot_cpu.py /tmp/long1000

The frames are checked by 2 worker processes first (``open_sequence(workers=2)``); they are not counted.
"""

from __future__ import annotations

import json
import sys
import time

from meshlab_motion import exchange, method
from meshlab_motion.codec import EncodeOptions
from meshlab_motion.codec.encode import choose_params
from meshlab_motion.codec.plan import plan_file


def main():
    src = exchange.open_sequence(sys.argv[1], workers=2)
    opts = EncodeOptions(target_kg=0.2, choose="auto")
    t = time.process_time()
    params, choice = choose_params(src, method.Params(), opts)
    t_choice = time.process_time() - t
    t = time.process_time()
    plan = plan_file(src, params, opts)
    t_plan = time.process_time() - t
    print(json.dumps({"choice_cpu": t_choice, "plan_cpu": t_plan, "seconds": plan.seconds,
                      "chosen": choice["chosen"], "n_jobs": len(plan.jobs), "shapes": plan.header.n_shapes}))


if __name__ == "__main__":
    main()
