"""cpsmc's Hydra sweeper and launcher (``hydra/sweeper=cpsmc``,
``hydra/launcher=cpsmc``, the defaults of ``-m``): the basic sweeper's and
launcher's behaviour, with every job composed once and checked before the
first one runs (:mod:`hydra_plugins.cpsmc_sweeper.cpsmc_sweeper`)."""
