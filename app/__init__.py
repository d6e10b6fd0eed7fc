"""The service and command line around the `estimator` library: files, threads, sockets."""
