# Python logging of a run (marl_restore/logs.py): plain console lines, the full record in the job log.
version: 1
formatters:
  console:
    (): marl_restore.logs.ConsoleFormatter
    format: '%(message)s'
  file:
    format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: console
    stream: ext://sys.stdout
  file:
    class: marl_restore.logs.JobLogHandler   # a logging.FileHandler; disk full: one warning
    formatter: file
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
