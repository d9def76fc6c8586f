"""The training loop's step -> batch mapping (``_BatchOrder``): a function of the step alone,
which is what lets a resumed run replay the batches of an uninterrupted one."""

import numpy as np

from scenic_usd.train.loop import _BatchOrder


def test_batches_depend_on_the_step_alone():
    data = range(10)
    walked = _BatchOrder(data, batch_size=3, seed=10, rank=0, world=1)
    seq = [walked.at(s) for s in range(7)]  # crosses two epoch boundaries (3 steps per epoch)
    assert [e for e, _ in seq] == [0, 0, 0, 1, 1, 1, 2]
    for s in (6, 0, 4, 2):  # fresh orders asked out of sequence give the same batches
        e, idx = _BatchOrder(data, 3, 10, 0, 1).at(s)
        assert e == seq[s][0] and np.array_equal(idx, seq[s][1])
    # drop_last: one epoch's batches are distinct windows; epochs are shuffled differently
    epoch0 = np.concatenate([idx for e, idx in seq if e == 0])
    assert len(set(epoch0.tolist())) == 9
    assert not np.array_equal(epoch0, np.concatenate([idx for e, idx in seq if e == 1]))


def test_ranks_split_the_global_batch_and_small_data_repeats():
    one = _BatchOrder(range(8), 4, 3, 0, 1).at(0)[1]
    r0, r1 = (_BatchOrder(range(8), 2, 3, r, 2).at(0)[1] for r in (0, 1))
    assert np.array_equal(one[0::2], r0) and np.array_equal(one[1::2], r1)
    order = _BatchOrder(range(3), 5, 0, 0, 1)  # fewer windows than one batch: repeated to fill it
    e, idx = order.at(4)
    assert order.steps_per_epoch == 1 and e == 4 and len(idx) == 5 and set(idx.tolist()) == {0, 1, 2}
