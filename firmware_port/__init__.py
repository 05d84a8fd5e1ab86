"""C99 port of the estimator for an STM32F4-class flight controller, and its Python loader."""
