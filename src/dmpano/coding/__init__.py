"""Very low bit-rate coding with the DMP (``dmpano encode`` / ``dmpano decode``): see
:mod:`dmpano.coding.codec` and docs/dmpv.md."""
