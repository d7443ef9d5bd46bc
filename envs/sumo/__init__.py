"""SUMO (libsumo) simulator backend: `backend.SumoBackend`, its `params.SumoParams`, network builds
(`netbuild`), demand (`demand`), the static map (`netmap`), pose conversions (`convert`) and the
ego's kinematic bicycle (`kinematics`). Importing this package does not import libsumo."""
