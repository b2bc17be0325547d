"""Learning agents for ebenv: PPO-trained triggers shared by every loop (needs the ``rl`` extra).

:mod:`agents.commands` adds ``train``, ``evaluate``, ``compare``, ``export`` and ``demo`` to the ``ebenv``
command through the ``ebenv.commands`` entry point; ``ebenv`` itself never imports this package.
"""
