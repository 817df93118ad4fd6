"""File formats: Pinocchio's ``skeleton.out`` / ``attachment.out`` (:mod:`rigjax.io.pinocchio`) and
skinned glTF 2.0 (:mod:`rigjax.io.gltf`)."""
