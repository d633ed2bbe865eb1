# Parallel collection (paper: four agents): torchrl MultiSyncCollector, num_workers processes x a batched env each.
total_frames: ${scenario.total_frames}  # environment steps over all workers (scenario sets the paper budget)
frames_per_batch: 400     # frames per collector batch, over all workers (num_workers * envs_per_worker divides it)
num_workers: 4            # worker processes (the paper's 4 parallel agents)
envs_per_worker: 1        # robots stepped together in each worker's batched env
init_random_frames: 1000  # uniform-random actions before the policy acts (rounded up to frames_per_batch)
learner_threads: auto     # learner torch threads: auto = every core, minus those other processes keep busy (re-decided every 5 s,
                          # nav/threads.py; a fixed all-core learner collapsed 40x beside another busy process) | N | null = all cores
start_method: forkserver  # how workers start: forkserver (one server imports torch, torchrl and mujoco; each worker
                          # forks from it: 300 frames in 3.7 s, not 21) | spawn (each worker imports them again)
