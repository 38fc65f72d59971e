"""The telemetry recorder (``tandem-recorder``, also ``tandem-gcs record``): every tandem message
on the bus into Rerun recordings, one file per flight.

``node`` the process (its bus loop, the file rotation, privilege dropping, ``run_record``),
``views`` one flight's recording and its views for people, ``segments`` a recording's files on
disk, ``columns`` the raw Arrow columns, ``blueprint`` the default viewer layout, ``config``
recorder.toml.
"""
