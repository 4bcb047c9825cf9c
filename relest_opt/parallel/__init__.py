"""The distributed schemes run as message-passing programs (``relest-opt mpi``)."""
