import subprocess
import sys


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_import_registers_without_loading_the_simulator_or_torch():
    out = _run(
        "import sys, gymnasium as gym, push_env; "
        "print('BlockPush8-v0' in gym.registry, 'pybullet' in sys.modules, "
        "'torch' in sys.modules)")
    assert out == "True False False"


def test_make_without_importing_push_env_first():
    # The registry entry point is a string, so gym.make works once the package is imported
    # anywhere; here through the "module:EnvId" form.
    out = _run(
        "import gymnasium as gym; env = gym.make('push_env:BlockPush1-v0', image_size=(8, 8)); "
        "obs, _ = env.reset(seed=0); print(obs['rgb'].shape, 'torch' in __import__('sys').modules)")
    assert out == "(8, 8, 3) False"


def test_geometry_needs_no_simulator():
    out = _run("import sys, push_env.geometry as g; "
               "print(g.BOARD_DEPTH, g.CONTROL_DT, 'pybullet' in sys.modules)")
    assert out in ("0.44999999999999996 0.1 False", "0.45 0.1 False")


def test_making_and_resetting_an_env_prints_nothing():
    """PyBullet's banner (build time at import, ``argv[0]=`` per connection) is silenced."""
    done = subprocess.run(
        [sys.executable, "-c", "import gymnasium as gym, push_env; "
         "env = gym.make('BlockPush1-v0', image_size=(8, 8)); env.reset(seed=0); env.close(); "
         "gym.make('BlockPush1-v0', image_size=(8, 8)).reset(seed=1); print('done')"],
        capture_output=True, text=True, check=True)
    assert (done.stdout, done.stderr) == ("done\n", "")


def test_a_new_connection_prints_nothing_and_keeps_earlier_output(capfd):
    import gymnasium as gym

    import push_env  # noqa: F401

    print("before", flush=False)  # still buffered when the connection silences the fds
    env = gym.make("BlockPush1-v0", image_size=(8, 8))
    env.reset(seed=0)
    env.close()
    assert capfd.readouterr() == ("before\n", "")
