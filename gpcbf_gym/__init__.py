"""gpcbf_gym: GP-CBF safety filter and Gymnasium navigation environments.

Importing the package registers the environments::

    gpcbf_gym/SimpleNav-v0    SimpleNav (simulation): 10 × 10 m, four cylinders, 5 goals
    gpcbf_gym/SimpleNavHW-v0  SimpleNav (hardware): five rectangles, 6 goals
    gpcbf_gym/Warehouse-v0    Warehouse: 30 × 50 m, shelving rows and pillars, 9 goals
    gpcbf_gym/Nav-v0          any world: gym.make("gpcbf_gym/Nav-v0", world=World | name | path)
    gpcbf_gym/RandomNav-v0    a new generated world per reset: kind="forest" | "rooms" | "maze" | "warehouse" | [...]
    gpcbf_gym/BARN-v0         the BARN challenge: world_index=0…299 (or world_indices=... drawn per reset), 100 s
"""
from typing import TYPE_CHECKING, Any, Optional

from . import _compile_cache

_compile_cache.configure()  # before any module imports JAX

from . import dynamics  # noqa: E402
from .dynamics import ControlAffineDynamics, Jackal4D, Unicycle3D  # noqa: E402
from .registration import ENV_IDS  # noqa: E402
from .worlds import World, get_world, load_world  # noqa: E402

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.vector import VectorEnv

__version__ = "0.1.0"
__all__ = [
    "ControlAffineDynamics",
    "Jackal4D",
    "Unicycle3D",
    "dynamics",
    "World",
    "get_world",
    "load_world",
    "NavEnv",
    "ENV_IDS",
    "make_vec",
    "__version__",
]


def make_vec(id: "str | EnvSpec", num_envs: int = 1, vectorization_mode: Optional[str] = None,
             vector_kwargs: Optional[dict[str, Any]] = None, **kwargs: Any) -> "VectorEnv":
    """``gymnasium.make_vec``, with ``"async"`` sub-envs started by ``spawn`` unless
    ``vector_kwargs`` names a ``context``.

    A process forked after JAX has started (``fork`` is the POSIX default, and the async vector
    env builds one env, filter and all, in the parent first) cannot run the filter's JAX code, so
    the forked sub-envs fail and the parent sees only a dropped pipe. Spawned sub-envs import the
    main module again: a script that builds one needs the ``if __name__ == "__main__":`` guard.

    :param id: the env id, e.g. ``"gpcbf_gym/SimpleNav-v0"``.
    :param num_envs: number of sub-envs.
    :param vectorization_mode: ``"sync"``, ``"async"`` or ``None`` (Gymnasium's choice).
    :param vector_kwargs: kwargs of the vector env (``context`` defaults to ``"spawn"`` for async).
    :param kwargs: the rest of ``gymnasium.make_vec``'s arguments (``wrappers=[GPCBF]``, env kwargs).
    :returns: the vector env.
    """
    import gymnasium as gym

    vector_kwargs = dict(vector_kwargs or {})
    if str(getattr(vectorization_mode, "value", vectorization_mode)) == "async":
        vector_kwargs.setdefault("context", "spawn")
    return gym.make_vec(id, num_envs=num_envs, vectorization_mode=vectorization_mode, vector_kwargs=vector_kwargs, **kwargs)


def __getattr__(name: str):
    # NavEnv pulls in pymunk; import it lazily so `import gpcbf_gym` stays light for the core.
    if name == "NavEnv":
        from .envs.nav_env import NavEnv

        return NavEnv
    raise AttributeError(f"module 'gpcbf_gym' has no attribute {name!r}")
