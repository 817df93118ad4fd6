"""File formats: Pinocchio's ``skeleton.out`` / ``attachment.out`` (:mod:`rigjax.io.pinocchio`)."""
