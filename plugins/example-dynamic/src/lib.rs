//! Example dynamic plugin (under construction).
