#!/usr/bin/env python3
"""Record GA3C-CADRL network inputs (and the package's own TF outputs) from the package's simulator.

Runs episodes of `gym-collision-avoidance==0.0.3` in which every GA3C-CADRL agent uses the
IROS18 checkpoint exactly as the package's evaluation entry "GA3C-CADRL-10" configures it
(experiments/src/env_utils.py: sensor `other_agents_states` with
agent_sorting_method="closest_last", max_num_other_agents_observed=19; config class
FullTestSuite: 19 other-agent rows, DT = 0.1 s). Every call of the package's
`NetworkVPCore.predict_p` is intercepted: the 138-float input row the network really sees (after
the package's own `crop_x`) and the 11 probabilities that the package's TF session returned are
logged. A random subsample is written to an .npz that verify.py reads.

Scenarios: antipodal circle swaps (2..19 agents) and the package's random test cases (2..19
agents, a mix of GA3C-CADRL, non-cooperative and static agents).

Needs the simulator's extra packages (requirements-sim.txt) on top of requirements.txt.
    python models/ga3c_cadrl/record_sim_inputs.py      # writes models/ga3c_cadrl/sim_inputs.npz
"""

import argparse
import os
import sys
from pathlib import Path

# The package reads its config class from the environment at import time.
os.environ["GYM_CONFIG_CLASS"] = "FullTestSuite"
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

import numpy as np

HERE = Path(__file__).resolve().parent

# "GA3C-CADRL-10" in gym_collision_avoidance/experiments/src/env_utils.py
SENSOR_ARGS = {"agent_sorting_method": "closest_last", "max_num_other_agents_observed": 19}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "sim_inputs.npz")
    ap.add_argument("--keep", type=int, default=2000, help="inputs kept (random subsample)")
    ap.add_argument("--random-episodes", type=int, default=24)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sorting", default=SENSOR_ARGS["agent_sorting_method"],
                    choices=["closest_last", "closest_first"],
                    help="row order (closest_last is what the package uses for IROS18)")
    args = ap.parse_args()

    import tensorflow.compat.v1 as tf
    tf.disable_eager_execution()
    tf.logging.set_verbosity(tf.logging.ERROR)

    from gym_collision_avoidance.envs import Config
    import gym_collision_avoidance.envs.test_cases as tc
    from gym_collision_avoidance.envs.collision_avoidance_env import CollisionAvoidanceEnv
    from gym_collision_avoidance.envs.policies.GA3C_CADRL import network

    Config.SAVE_EPISODE_PLOTS = Config.SHOW_EPISODE_PLOTS = Config.ANIMATE_EPISODES = False
    assert Config.MAX_NUM_OTHER_AGENTS_OBSERVED == 19

    # Intercept every network query.
    log_x, log_p = [], []
    original_predict_p = network.NetworkVPCore.predict_p

    def logging_predict_p(self, x):
        p = original_predict_p(self, x)
        log_x.append(np.asarray(self.crop_x(x), dtype=np.float32).copy())
        log_p.append(np.asarray(p, dtype=np.float32).copy())
        return p

    network.NetworkVPCore.predict_p = logging_predict_p

    rng = np.random.RandomState(args.seed)
    np.random.seed(args.seed)  # the package's test-case generators use the global RNG

    scenarios = []
    for n in (2, 3, 4, 6, 8, 10, 12, 14, 16, 19):
        scenarios.append((f"circle-{n}", lambda n=n: tc.cadrl_test_case_to_agents(
            tc.gen_circle_test_case(n, 4.0 + 0.25 * n), policies="GA3C_CADRL")))
    for i in range(args.random_episodes):
        n = int(rng.randint(2, 20))
        side = float(rng.uniform(4, 5) if n < 5 else rng.uniform(6, 8))
        scenarios.append((f"random-{n}", lambda n=n, side=side: tc.get_testcase_random(
            num_agents=n, side_length=side, speed_bnds=[0.5, 1.5], radius_bnds=[0.2, 0.6],
            policies=["GA3C_CADRL", "noncoop", "static"], policy_distr=[0.8, 0.1, 0.1],
            policy_to_ensure="GA3C_CADRL")))

    env = CollisionAvoidanceEnv()
    env.set_plot_save_dir("/tmp/ga3c_cadrl_record_plots/")
    goals = collisions = ga3c_agents = 0
    for name, make_agents in scenarios:
        agents = make_agents()
        for agent in agents:
            if hasattr(agent.policy, "initialize_network"):
                agent.policy.initialize_network()
            for sensor in agent.sensors:
                sensor.set_args({**SENSOR_ARGS, "agent_sorting_method": args.sorting})
        env.set_agents(agents)
        env.reset()
        for _ in range(1000):
            _, _, game_over, _, _ = env.step({})
            if game_over:
                break
        for agent in agents:
            if agent.policy.str == "GA3C_CADRL":
                ga3c_agents += 1
                goals += bool(agent.is_at_goal)
                collisions += bool(agent.in_collision)
        print(f"{name:>10}: {len(log_x)} queries so far", file=sys.stderr)
        for agent in agents:  # free the per-agent TF sessions
            if hasattr(agent.policy, "nn") and hasattr(agent.policy.nn, "sess"):
                agent.policy.nn.sess.close()

    x = np.concatenate(log_x)
    p = np.concatenate(log_p)
    keep = np.sort(rng.choice(len(x), size=min(args.keep, len(x)), replace=False))
    np.savez_compressed(args.out, x=x[keep], p_tf_package=p[keep])
    k = x[keep, 0]
    print(f"{len(x)} queries in {len(scenarios)} episodes; GA3C-CADRL agents at goal "
          f"{goals}/{ga3c_agents}, in collision {collisions}/{ga3c_agents} (sorting={args.sorting})")
    print(f"kept {len(keep)} -> {args.out}; k histogram (0..19): "
          f"{np.bincount(k.astype(int), minlength=20).tolist()}")


if __name__ == "__main__":
    main()
