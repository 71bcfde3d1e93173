"""Data sets: input waveforms, the data-set files, generation from a plant, import of measured CSV."""
