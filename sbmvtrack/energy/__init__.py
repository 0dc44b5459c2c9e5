"""Energy (paper Sec. 4): the layer table and spike recorder (``accounting``) and the formula with its
constants (``formula``)."""
