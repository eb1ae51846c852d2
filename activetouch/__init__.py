"""activetouch: learning active tactile perception through belief-space control (JAX).

Pure functions over pytrees, all jit/vmap-able (shapes in each docstring):

    params = activetouch.init_params(key, activetouch.ModelConfig())
    beliefs = activetouch.filter_sequence(params, belief0, actions, obs)   # lax.scan EKF
    value = activetouch.loss(params, batch, key)                           # alpha*(-L_o) + L_m
    state, metrics = activetouch.train_step(train_state, batch, key)
    action, info = activetouch.plan(params, belief, key, activetouch.PlanConfig())

Names load lazily so that `import activetouch` (and the CLI's argument checks) stay fast.
"""

__version__ = "0.1.0"

_EXPORTS = {
    "activetouch.config": ("ModelConfig", "LossConfig", "TrainConfig"),
    "activetouch.models": ("init_params", "Params"),
    "activetouch.filter": ("Belief", "initial_belief", "predict", "update", "filter_step",
                           "filter_sequence", "filter_sequence_with_predictions", "property_mean_std"),
    "activetouch.losses": ("loss",),
    "activetouch.train": ("train_step", "init_train_state", "TrainState", "fit"),
    "activetouch.data": ("Dataset", "Batch", "make_dataset", "refresh_beliefs"),
    "activetouch.mpc": ("plan", "plan_batch", "plan_jit", "PlanConfig", "PlanInfo"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'activetouch' has no attribute {name!r}")


def __dir__():
    return __all__
