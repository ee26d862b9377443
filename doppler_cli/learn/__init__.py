"""Training loops: the option diffusion model (``train_diffusion``), the option critic
(``train_critic``, Algorithm 1) and LTLDoG-R's regressor (``train_regressor``), each a part of
one training frame (``loop``, on the run control of ``run``); their settings declared once
(``settings``; ``diffusion_config``, ``critic_config``, ``regressor_config``), the datasets
ready for training (``data``), k-step windows (``windows``), the closure's rewards
(``transitions``) and what ``--preview`` draws (``previews``)."""
