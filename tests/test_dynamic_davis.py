"""Moving objects on real footage: the DAVIS 2016 clips of ../shared/data/davis.

Only each clip's main object is annotated; detected objects that overlap no annotated
pixel are other movers (or parallax) and are counted apart, not as false positives of the
main object. Frames are halved (427x240) to keep the run short. The bounds are the
present figures less a margin, above the issue's target (F >= 0.7) on its three clips.
bmx-trees (a camera moving through trees, a thin rider partly occluded by them) is the
hardest of those: its false pixels are mostly the background inside the wheels and
between the rider's arms and body, which the outline encloses.

Two more clips of the folder, never tuned on, are held to their present figures only:
dance-twirl (a dancer turning on the spot; recall 0.56: her thin arms' residual no
longer seeds an object alone since the seeds are opened against specks, F 0.708 ->
0.673, while the unlabelled objects of the five clips fell from 347 to 223) and
soapbox (the camera
follows a cart that grows to fill half the frame: by the end the cart is missed and the
background flagged, as the pair motions follow the cart; outside what a panning camera
assumes).
"""

from __future__ import annotations

import pytest

from dmpano.dynamic.score import MainObjectScore, objects_of, read_davis, score_main_object

from conftest import shared_path

#: the issue's target: F-measure of the main object on every clip
TARGET = 0.7
#: sequence -> least F-measure of the main object (present figure less a margin)
BOUNDS = {"scooter-black": 0.8, "car-shadow": 0.79, "bmx-trees": 0.72}
#: clips outside the issue's target: least F-measure (present figure less a margin)
HELD_OUT = {"dance-twirl": 0.65, "soapbox": 0.33}


def _score(seq: str) -> MainObjectScore:
    frames, masks = read_davis(shared_path("davis"), seq)
    return score_main_object(objects_of(frames), masks)


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("seq", list(BOUNDS) + list(HELD_OUT))
def test_main_object_f_measure(seq):
    sc = _score(seq)
    p, r, f, other = sc.precision, sc.recall, sc.f, sc.other
    print(f"{seq}: P {p:.3f} R {r:.3f} F {f:.3f}; {other} other objects (unlabelled)")
    least = max(BOUNDS[seq], TARGET) if seq in BOUNDS else HELD_OUT[seq]
    assert f >= least, (p, r, f)
