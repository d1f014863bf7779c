"""robosuite and RoboCasa task catalogue: cameras, goal texts, task lists, proprio keys, the preprocessor."""

from __future__ import annotations

from typing import Any

from fourierpc.geometry import PointCloudPreprocessor

__all__ = [
    "PROPRIO_KEYS",
    "ROBOCASA_ABLATION_TASKS",
    "ROBOCASA_CAMERAS",
    "ROBOCASA_DYNAMIC_GOALS",
    "ROBOCASA_GOALS",
    "ROBOCASA_PROPRIO_KEYS",
    "ROBOCASA_TASKS",
    "ROBOSUITE_CAMERAS",
    "ROBOSUITE_GOALS",
    "import_robocasa",
    "robocasa_goal",
    "robocasa_preprocessor",
]


ROBOSUITE_CAMERAS = ("agentview", "sideview", "robot0_eye_in_hand")


"""Two static cameras and the eye-in-hand camera of robosuite's single-arm tasks."""


ROBOCASA_CAMERAS = ("robot0_agentview_left", "robot0_agentview_right", "robot0_eye_in_hand")


"""RoboCasa's two agent-view cameras and the eye-in-hand camera."""


ROBOSUITE_GOALS: dict[str, str] = {
    "Lift": "Lift the cube.",
    "Door": "Open the door.",
    "NutAssemblySquare": "Put the square nut on the square peg.",
    "NutAssemblyRound": "Put the round nut on the round peg.",
    "Stack": "Stack the red cube on the green cube.",
    "PickPlaceCan": "Put the can into its bin.",
    "ToolHang": "Hang the tool on the stand.",
    "Wipe": "Wipe the table.",
}


"""Goal texts of robosuite tasks (RoboCasa episodes carry their own in ``ep_meta["lang"]``)."""


ROBOCASA_GOALS: dict[str, str] = {
    "CoffeeServeMug": "Remove the mug from the holder and place it on the counter.",
    "CoffeeSetupMug": "Place the mug into the coffee machine's mug holder.",
    "CoffeePressButton": "Press the button to pour coffee into the mug.",
    "TurnOnMicrowave": "Start the microwave by pressing the start button.",
    "TurnOffMicrowave": "Stop the microwave by pressing the stop button.",
    "TurnOnSinkFaucet": "Turn on the sink faucet to start water flow.",
    "TurnOffSinkFaucet": "Turn off the sink faucet to stop water flow.",
    "TurnSinkSpout": "Rotate the sink spout.",
    "TurnOnStove": "Turn on a specific stove burner by twisting its knob.",
    "TurnOffStove": "Turn off a specific stove burner by twisting its knob.",
    "OpenDrawer": "Open a drawer.",
    "CloseDrawer": "Close a drawer.",
    "OpenSingleDoor": "Open a microwave door or a cabinet with a single door.",
    "CloseSingleDoor": "Close a microwave door or a cabinet with a single door.",
    "OpenDoubleDoor": "Open a cabinet with two opposite-facing doors.",
    "CloseDoubleDoor": "Close a cabinet with two opposite-facing doors.",
}


"""Goal texts of the paper's 16 RoboCasa tasks (appendix table "RoboCasa evaluation tasks")."""


ROBOCASA_TASKS = tuple(ROBOCASA_GOALS)


"""The paper's 16 RoboCasa atomic tasks (all but the 8 pick-and-place tasks and NavigateKitchen)."""


ROBOCASA_ABLATION_TASKS = (
    "CoffeePressButton",
    "TurnOnMicrowave",
    "TurnOffMicrowave",
    "TurnOnSinkFaucet",
    "TurnOffSinkFaucet",
    "TurnSinkSpout",
    "TurnOnStove",
    "TurnOffStove",
)


"""The 8-task subset of the paper's ablations (the Pressing Buttons, Turning Levers and Twisting Knobs groups)."""


ROBOCASA_DYNAMIC_GOALS = frozenset({"TurnSinkSpout", "TurnOnStove", "TurnOffStove"})


"""Tasks whose goal varies per episode (the paper notes it): their text comes from the episode's ``ep_meta``."""


def robocasa_goal(task: str, episode_lang: str | None = None, source: str = "paper") -> str:
    """The goal text of a RoboCasa episode.

    Args:
        task: RoboCasa task name.
        episode_lang: The episode's own text (``ep_meta["lang"]``), if any.
        source: ``"paper"``: the paper's table text, except for the tasks in ``ROBOCASA_DYNAMIC_GOALS``
            (which burner, which direction), which keep the episode's text; ``"episode"``: the episode's
            text wherever it has one.

    Returns:
        The text.

    Raises:
        ValueError: If ``source`` is unknown.
    """
    if source not in ("paper", "episode"):
        raise ValueError(f"robocasa_goal: source must be 'paper' or 'episode', got {source!r}")
    if source == "paper" and task in ROBOCASA_GOALS and not (task in ROBOCASA_DYNAMIC_GOALS and episode_lang):
        return ROBOCASA_GOALS[task]
    return str(episode_lang or ROBOCASA_GOALS.get(task) or ROBOSUITE_GOALS.get(task, f"Solve {task}."))


PROPRIO_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


"""robosuite observation keys concatenated into ``Observation.proprio`` (3 + 4 + 2 = 9)."""


ROBOCASA_PROPRIO_KEYS = ("robot0_base_to_eef_pos", "robot0_base_to_eef_quat", "robot0_gripper_qpos")


"""RoboCasa's proprioception keys (end effector relative to the mobile base)."""


def robocasa_preprocessor(**overrides: Any) -> PointCloudPreprocessor:
    """The paper's RoboCasa preprocessing (10 m max depth, 32768 random points, 1 cm voxels, no crop, no table removal).

    Nothing is cropped, as in the paper: every point within 10 m of depth reaches the policy (the episode
    cache stores coordinates to 0.1 mm over +-214 km, so its format cuts nothing off either).

    Args:
        **overrides: Constructor arguments of ``PointCloudPreprocessor`` to change.

    Returns:
        The preprocessor.
    """
    params: dict[str, Any] = dict(
        max_depth=10.0,
        table_height=None,
        num_random=32768,
        voxel_size=0.01,
        allow_empty=True,
    )
    params.update(overrides)
    return PointCloudPreprocessor(**params)


def import_robocasa() -> Any:
    """Import ``robocasa`` (registers its kitchen envs with robosuite).

    Returns:
        The module.

    Raises:
        ImportError: With the install steps, when RoboCasa is not installed.
    """
    try:
        import robocasa  # type: ignore[import-not-found]
    except ImportError as err:
        raise ImportError(
            "RoboCasa is not installed: it is not on PyPI, and its kitchen assets (about 10 GB) come from "
            "its own file host. Install it from its repository (`pip install -e robocasa` and "
            "`python robocasa/scripts/download_kitchen_assets.py`), or use the robosuite tasks "
            f"(make_env('robosuite', env_name='Lift')) ({err})"
        ) from err
    return robocasa
