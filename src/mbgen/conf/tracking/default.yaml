# MLflow. The default store is an embedded SQLite file in the working folder.
enabled: true
uri: sqlite:///${paths.work_dir}/mlflow.db
artifact_location: ${paths.work_dir}/mlartifacts
experiment: mbgen
# when the server at `uri` cannot be reached: fail at start (false) or use the local store (true)
fallback_to_local: false
# seconds to wait for a remote server before giving up
connect_timeout: 10
# extra tags on the parent run (e.g. sweep: my-study)
tags: {}
