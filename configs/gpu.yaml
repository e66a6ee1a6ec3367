# The main job on a GPU (the default when JAX sees one): the recipe, configs/recipe.yaml, on the MJX backend.
# Its stages, gates, stop rule, physics, rewards and controller settings come from recipe.yaml (`extends`);
# this file changes only the backend and the population (tests/test_task.py checks that nothing else differs).
#
# Population 1024 (the recipe's 128 times 8), with the recipe's sigma and learning rate:
# - ES's gradient estimate is a mean over the population's antithetic pairs, so its noise falls as
#   1/sqrt(population): at 1024 about 2.8 times less than at 128. On a GPU the extra members cost little
#   wall time per generation while the device is not yet saturated (one fused program runs them all).
# - sigma is the scale at which the return is smoothed and probed, which does not depend on the population,
#   so it stays the recipe's (0.03, then 0.02 in the tracking stage).
# - The optimizer is Adam(W): its step per coordinate is about the learning rate whatever the gradient's
#   size, so a cleaner gradient with the same rate moves as far per generation, in a better direction. The
#   anchors do the same: OpenAI-ES (Salimans et al. 2017) kept Adam's rate fixed as it scaled to ~1,000s of
#   workers, and brax's ES trainer takes the population as a free knob beside a fixed Adam rate.
# Size it to a device with `es.population_size=N` (even; a multiple of the GPU count): docs/training.md "On a GPU".
extends: recipe
es:
  population_size: 1024
train:
  backend: mjx
