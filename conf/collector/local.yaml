# Collection on this machine (marl_restore.config.CollectorConfig, marl_restore.loops.collection).
backend: local
workers: 1           # 1: in-process collector; W > 1: W worker processes (TorchRL MultiSyncCollector), each
                     #   with its own env, OpenDSS engine and joint oracle, one episode each per batch
ray_address: null    # collector=ray only
overlap: true        # W > 1 on local: the workers collect the next batch while the learner trains on this one
                     #   (that batch acts on the weights of one batch before; false: collection and learning alternate)
