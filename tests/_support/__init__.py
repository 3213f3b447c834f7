"""What the tests share that is not a test: reference forms (``literal_epc``), an exact
thin-lens truth (``rgbd_truth``), and scripts the tests run in fresh processes
(``oclgrind_driver``, ``abi_probe``, ``render_every_model``)."""
