"""Many videos at once: ``dmpano batch`` on Dask (see :mod:`dmpano.many.run`).

Public API
----------
batch(inputs, out_dir, client=None, ...) -> list of records : build every input into
    ``out_dir/<name>/`` on a Dask cluster (:func:`dmpano.many.run.batch`).
BatchConfig : workers, retries, force, tour, site.
find_inputs(specs, out_dir) : the inputs a batch would build, named.
"""

from dmpano.many.inputs import BatchInput, find_inputs
from dmpano.many.run import BatchConfig, BatchState, batch

__all__ = ["BatchConfig", "BatchInput", "BatchState", "batch", "find_inputs"]
