"""dmpano: dynamic and multi-resolution 360° panoramas from hand-held video.

After Zhu, Xu, Riseman & Hanson, *Fast Construction of Dynamic and Multi-Resolution
360° Panorama from Video Sequences*, UMass TR 99-10 (1999).

Public API
----------
build(input, output, config=BuildConfig(), force=False, ...) -> Bundle : the whole
    pipeline (:func:`dmpano.pipeline.build`).
batch(inputs, out_dir, client=None, ...) -> list of dict : many inputs built on Dask
    (:func:`dmpano.many.batch`).
Bundle.open(path) -> Bundle : a validated bundle folder (:class:`dmpano.bundle.Bundle`).
BuildConfig : every stage's configuration.
DmpanoError : the base of every error dmpano raises for users.
"""

from dmpano.errors import DmpanoError

__version__ = "0.1.0"

__all__ = ["BuildConfig", "Bundle", "DmpanoError", "__version__", "batch", "build"]


def __getattr__(name: str):
    # the pipeline pulls in every stage: imported when first asked for, so that
    # `import dmpano` (and the CLI's start) stays light
    if name in ("build", "BuildConfig"):
        from dmpano import pipeline

        return getattr(pipeline, name)
    if name == "batch":
        from dmpano.many import batch

        return batch
    if name == "Bundle":
        from dmpano.bundle import Bundle

        return Bundle
    raise AttributeError(f"module 'dmpano' has no attribute {name!r}")
