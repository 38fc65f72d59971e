"""The telemetry recorder (``tandem-recorder``, also ``tandem-gcs record``): every tandem message
on the bus into Rerun recordings, one file per flight.

``__main__`` the process (arguments, bus, privilege dropping, ``run_record``), ``node`` its
shell (queue, threads, carrying out the rotation's actions), ``rotation`` which file each
message goes into (pure), ``merges`` closed files merged in the background, ``views`` one
flight's recording and its views for people, ``segments`` a recording's files on disk,
``columns`` the raw Arrow columns, ``blueprint`` the default viewer layout, ``config``
recorder.toml.
"""
