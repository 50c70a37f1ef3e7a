"""Built-in boundary detectors (``fixed``, ``error-drift``, ``map-change``), registered through the
``scl_framework.detectors`` entry-point group exactly as a third-party package registers its own."""
