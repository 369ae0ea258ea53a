"""hiviz worker: the job farm (Redis + RQ) and the same planner and assembler run locally.

    spec.py        JobSpec, shared with the API (no Redis, no core needed to import it)
    planner.py     windows (>= 32 px, partial edges, filter apron), frame chunks, tasks
    storage.py     fsspec job folders: atomic and write-once publishing
    state.py       the farm's per-task state in Redis (token-fenced compare-and-set): the truth
    dispatch.py    Farm: submit, enqueue on RQ, cancel / pause / resume / retry / delete
    tasks.py       run_task(job_id, task_id, token): the one RQ task (render, assemble, finish)
    windows.py     rendering one window over consecutive frames (temporal coherence inside)
    assemble.py    stitching frames, job files (windows.json, job.json, report, archive)
    reaper.py      heartbeats, reaper of lost workers' tasks, reconciler against storage
    workerproc.py  FarmWorker (rq Worker): preload, caps, warm shutdown; `hiviz worker`
    scenes.py      scene references to compiled scenes; per-host pack cache
    local.py       render_local: the same tasks over a local process pool (`hiviz render`)
    client.py      submit_and_follow / download (`hiviz render --farm`)
    report/        the job page: figures + templates + static, for the dashboard and report.html
    redis_server.py  a private redis-server (AOF, noeviction) for `hiviz up` and tests
    settings.py    FarmSettings (HIVIZ_*)
"""
