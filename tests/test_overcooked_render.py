"""ASCII and RGB pictures of a game."""
import matplotlib.image
import numpy as np

from envs.overcooked import OvercookedParallelEnv
from envs.overcooked.render import ascii_view, rgb_array, save_png
from test_overcooked_rules import make

SOUP = {"name": "soup", "onions": 3, "tomatoes": 0, "tick": 20, "ready": True}


def test_ascii_shows_players_objects_and_pots():
    layout, _, s = make("cramped_room", [(1, 2, 3, SOUP), (3, 1, 1, "dish")], pots=[(3, 7)],
                        counters=[(0, 2, "onion")], timestep=12)
    text = ascii_view(s, layout).splitlines()
    assert text[:4] == ["X X P*X X", "O     2vO", "Xo1<    X", "X D X S X"]
    assert text[4:] == ["timestep 12", "player 1 at (1,2) facing west, holding soup",
                        "player 2 at (3,1) facing south, holding dish", "pot at (2, 0): 3 onions, cooking 7/20"]


def test_rgb_array_draws_the_state_and_saves_as_png(tmp_path):
    layout, _, s = make("cramped_room", [(1, 2, 0, None), (3, 1, 1, "onion")], pots=[(3, 20)])
    img = rgb_array(s, layout, cell=32)
    assert img.shape == (4 * 32, 5 * 32, 3) and img.dtype == np.uint8
    centre = lambda x, y: tuple(img[y * 32 + 16, x * 32 + 16])  # noqa: E731
    assert centre(1, 2) == (40, 90, 220)  # player 1's body
    assert centre(3, 1) == (245, 210, 40)  # player 2 holds an onion
    assert tuple(img[0 * 32 + 26, 2 * 32 + 16]) == (80, 200, 80)  # the pot's timer bar: ready
    empty = rgb_array(make("cramped_room", [(1, 2, 0, None), (3, 1, 1, None)])[2], layout, cell=32)
    assert not np.array_equal(img, empty)
    path = tmp_path / "state.png"
    save_png(path, img)
    assert matplotlib.image.imread(path).shape[:2] == (128, 160)


def test_pettingzoo_render_modes():
    env = OvercookedParallelEnv("counter_circuit", render_mode="rgb_array")
    env.reset()
    assert env.render().shape == (5 * 48, 8 * 48, 3)
    env = OvercookedParallelEnv("counter_circuit", render_mode="ansi")
    env.reset()
    assert env.render().splitlines()[-1] == "pot at (4, 0): empty"
