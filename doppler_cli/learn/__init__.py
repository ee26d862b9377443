"""Training loops: the option diffusion model (``train_diffusion``), the option critic
(``train_critic``, Algorithm 1) and LTLDoG-R's regressor (``train_regressor``); the run control
they share (``run``), k-step windows (``windows``) and the closure's rewards (``transitions``)."""
