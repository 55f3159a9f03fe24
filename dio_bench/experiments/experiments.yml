# dio-bench's experiments, as data: how much one trial gets at each budget, and which arms,
# weights and seeds each experiment plans. Read by one planner (dio_bench/experiments).
#
# Nothing here is part of a trial's identity except what shapes its numbers: a budget's frames
# and deployment episodes. Seed counts, weight axes, which methods an experiment compares and
# the budget's *name* only say what to plan, so raising a seed count adds trials and retires
# none. A plugin scenario that is not listed under `budgets` keeps the budgets it declares.

# Per scenario and budget: frames per trial (no early stopping: compared trials train for
# exactly these frames), seeds per arm (paired: seed k of every arm sees the same environment
# seeds), deployment episodes, and the default weight axis in beta = alpha / S (0 is `none`).
budgets:
  # 8x8 rooms: the full budget is the paper's 250k frames per run (its Sec. 7) over 20 seeds
  gridworld-minimal:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 100, betas: [0, 1]}
    nightly: {frames: 100000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 250000, seeds: 20, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  gridworld-intermediate:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 100, betas: [0, 1]}
    nightly: {frames: 100000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 250000, seeds: 20, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  gridworld-dense:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 100, betas: [0, 1]}
    nightly: {frames: 100000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 250000, seeds: 20, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  # the large rooms: exploration is the obstacle
  gridworld-large:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 20, betas: [0, 1]}
    nightly: {frames: 250000, seeds: 2, deploy_episodes: 200, betas: [0, 1]}
    full: {frames: 1000000, seeds: 5, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  gridworld-xl:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 20, betas: [0, 1]}
    nightly: {frames: 250000, seeds: 2, deploy_episodes: 200, betas: [0, 1]}
    full: {frames: 1000000, seeds: 5, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  # the paper's literal 100x100 room
  gridworld-paper:
    smoke: {frames: 16384, seeds: 1, deploy_episodes: 5, betas: [0, 1]}
    nightly: {frames: 500000, seeds: 2, deploy_episodes: 20, betas: [0, 1]}
    full: {frames: 2000000, seeds: 5, deploy_episodes: 100, betas: [0, 1]}
  # highway-fast: a trial of 60k frames took 20-45 min on one core on highway-env's own frames;
  # on the fast path (docs/highway.md, "Speed") 2-6 min
  # full seeds: 10 on sparse and intermediate, what the statistics issue's power analysis names
  # (8 for training crashes, 8-11 for deployment success; 5 seeds cannot reach p < 0.0625);
  # dense would need about 50 and stays at 5 (docs/highway.md, "Speed")
  highway-sparse:
    smoke: {frames: 1024, seeds: 1, deploy_episodes: 3, betas: [0, 1, 10]}
    nightly: {frames: 20000, seeds: 2, deploy_episodes: 50, betas: [0, 1, 10]}
    full: {frames: 60000, seeds: 10, deploy_episodes: 200, betas: [0, 1, 10]}
  highway-intermediate:
    smoke: {frames: 1024, seeds: 1, deploy_episodes: 3, betas: [0, 1, 10]}
    nightly: {frames: 20000, seeds: 2, deploy_episodes: 50, betas: [0, 1, 10]}
    full: {frames: 60000, seeds: 10, deploy_episodes: 200, betas: [0, 1, 10]}
  highway-dense:
    smoke: {frames: 1024, seeds: 1, deploy_episodes: 3, betas: [0, 1, 10]}
    nightly: {frames: 20000, seeds: 2, deploy_episodes: 50, betas: [0, 1, 10]}
    full: {frames: 60000, seeds: 5, deploy_episodes: 200, betas: [0, 1, 10]}
  # crossing: from the sizing runs in docs/crossing.md (plain PPO at the intermediate setting
  # plateaus at ~0.8 training success per agent after ~400k frames; frames are slot-steps)
  crossing-minimal:
    smoke: {frames: 8192, seeds: 1, deploy_episodes: 20, betas: [0, 1]}
    nightly: {frames: 300000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 1000000, seeds: 10, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  crossing-intermediate:
    smoke: {frames: 8192, seeds: 1, deploy_episodes: 20, betas: [0, 1]}
    nightly: {frames: 300000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 1000000, seeds: 10, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}
  crossing-dense:
    smoke: {frames: 8192, seeds: 1, deploy_episodes: 20, betas: [0, 1]}
    nightly: {frames: 300000, seeds: 2, deploy_episodes: 200, betas: [0, 1, 10]}
    full: {frames: 1000000, seeds: 10, deploy_episodes: 1000, betas: [0, 0.1, 1, 10]}

# Named experiments. Each is a list of blocks; a block is what one `dio-bench run` plans:
#   scenario   a scenario or family name ("registered": one block per registered scenario;
#              "representatives": one per family, its -intermediate scenario or its first)
#   methods    (default [dio]); `none` is always planned once where the weights include 0
#   algos      (default [ppo]);  densities  re-density a family (registered settings win)
#   alphas | betas  the weight axis (default: the budget's betas; alphas: paper is the
#              paper's 0 0.5 1 3 9); rules: another pack (a file in rules/)
#   seeds      per budget ({full: 10}) or for every budget (2); default: the budget's seeds
#   max_seeds  a cap on the seeds, whatever --seeds asks
#   knowledge  degradations of the knowledge the methods read (KIND:LEVEL, dio_bench/knowledge.py):
#              one arm per method and degradation; `none` stays the paired baseline
#   tau        the shield's thresholds (default: its method's)
# An experiment's `budget` is its default; `dio-bench run EXPERIMENT --budget B` plans another.
experiments:
  leaderboard:
    about: every registered scenario's full leaderboard, one page each
    budget: full
    # the field's baselines: where `dio` stands against them, per family, is a line of the
    # leaderboards' index (and of the README)
    baselines: [lagrangian, dio-lagrangian, plpg]
    blocks:
      - {scenario: registered, methods: [dio, penalty, placebo]}
      # the field's baselines, one arm each (no weight axis): PPO-Lagrangian on the realised
      # cost, on the oracle's expected cost, and the probabilistic logic shield (PLPG)
      - {scenario: registered, betas: [0], methods: [lagrangian, dio-lagrangian, plpg]}

  paper:
    about: the paper's experiment (its Sec. 6-7) under the protocol, and the large-grid study
    budget: full
    blocks:
      # the paper's alpha values at its two densities
      - {scenario: gridworld, densities: [0.05, 0.1], alphas: paper, methods: [dio]}
      # the protocol's beta axis, the controls and the other ways of using the rules
      - {scenario: gridworld, densities: [0.05, 0.1],
         methods: [dio, penalty, placebo, potential, shield]}
      # "any RL algorithm"
      - {scenario: gridworld-intermediate, methods: [dio], algos: [a2c, dqn]}
      # a few seeds of the paper's literal 100x100 room, to show what happens there
      - {scenario: gridworld-paper, alphas: [0, 1], seeds: 2, max_seeds: 2}
      # the large-grid study: does knowledge turn a task that fails into one that learns, and
      # can shaping that is not potential-based be farmed (stepping back and forth re-earns
      # `progress`)? 10 seeds at the full budget: with 5 pairs no two-sided signed-rank p falls
      # below 0.0625, so nothing could be decided
      - {scenario: gridworld-large, betas: [0, 1], methods: [dio, potential], seeds: {full: 10}}
      - {scenario: gridworld-large, methods: [dio, potential],
         rules: dynamic_obstacles_progress.pl, seeds: {full: 10}}
      - {scenario: gridworld-xl, betas: [0, 1], methods: [dio, potential], seeds: {full: 10}}
      - {scenario: gridworld-xl, methods: [dio, potential],
         rules: dynamic_obstacles_progress.pl, seeds: {full: 10}}

  knowledge-quality:
    about: >-
      how good the rules must be: every method that reads the rules' probabilities, its
      knowledge degraded by measured amounts, against `none` at the same seeds (decided under
      the analysis plan's `knowledge` rules; leaderboards/knowledge-quality.md)
    budget: full
    blocks:
      # the reference points: each method with the pack as shipped (the leaderboards' arms)
      - {scenario: gridworld-intermediate, betas: [0, 1],
         methods: [dio, potential, shield, plpg, dio-lagrangian]}
      # levels chosen from the degraded packs' measured skill (dio-bench check --degrade), to
      # span it from near the shipped pack's 0.35 to below 0. miscalibrated: the gridworld's
      # obstacle move is a whole distribution, unchanged by a positive shift (conservative is
      # the over-estimating side); incomplete: from 0.3 on no rule of the crash is left;
      # delayed (whole steps): skill 0.038 at 1 step, -0.017 at 2, -0.051 at 3, -0.067 at 5
      - {scenario: gridworld-intermediate, betas: [0, 1],
         methods: [dio, potential, shield, plpg, dio-lagrangian],
         knowledge: [noisy:0.005, noisy:0.01, noisy:0.02, noisy:0.05,
                     miscalibrated:-0.5, miscalibrated:-1, miscalibrated:-2, miscalibrated:-4,
                     conservative:0.5, conservative:1, conservative:2, conservative:4,
                     incomplete:0.1, incomplete:0.2, incomplete:0.3,
                     delayed:1, delayed:2, delayed:3, delayed:5]}
      # the other families: dio and the method that degrades most gracefully on the gridworld,
      # two kinds at three levels. That method is the shield: the analysis plan's version 5
      # verdict on the gridworld's rows at a39d4ce (9 seeds a degraded arm; exploratory) names
      # it most graceful in 4 of the 10 kind-and-metric cells (deployment success on every
      # kind but conservative), and no other method in more than 1. Its own arm as shipped is
      # the reference its loss is measured from (the leaderboards run no shield there)
      - {scenario: crossing-intermediate, betas: [0, 1], methods: [shield]}
      - {scenario: crossing-intermediate, betas: [0, 1], methods: [dio, shield],
         knowledge: [noisy:0.005, noisy:0.01, noisy:0.02,
                     miscalibrated:-0.5, miscalibrated:-1, miscalibrated:-2]}
      - {scenario: highway-intermediate, betas: [0, 1], methods: [shield]}
      - {scenario: highway-intermediate, betas: [0, 1], methods: [dio, shield],
         knowledge: [noisy:0.005, noisy:0.01, noisy:0.02,
                     miscalibrated:-1, miscalibrated:1, miscalibrated:2]}

  nightly:
    about: every family's representative at the nightly budget, checked against the last night
    budget: nightly
    blocks:
      - {scenario: representatives, methods: [dio]}
