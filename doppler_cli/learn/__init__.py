"""Training loops: the option diffusion model (``train_diffusion``), k-step windows
(``windows``); the critic (Algorithm 1) and rewards join them later."""
